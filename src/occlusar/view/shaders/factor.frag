#version 330 core
// The factor a frame is multiplied by where the virtual objects shadow the real scene (composite.shadows,
// `ShadowMaps.darkening`): the pixel's surface point looked up, bilinearly, in the key light's map (the
// whole darkening of the surface that light sees, its depth) and, where that map does not see the point,
// in the contact map (darkening, surface depth); written as 1 - darkening, gamma-encoded.

in vec3 world;

uniform int has_key;
uniform mat4 key_from_world;
uniform vec4 key_k;  // fx, fy, cx, cy of the key map's camera, divided by the map's side
uniform sampler2D key_tex;  // rgb: darkening, a: surface depth (0 = none)
uniform mat4 contact_from_world;
uniform vec4 contact_k;
uniform sampler2D contact_tex;  // r: darkening, g: surface depth (0 = none)
uniform float object_size;
uniform float inv_gamma;

out vec4 frag_color;

void main()
{
    vec3 dark = vec3(0.0);
    bool rest = true;
    if (has_key != 0) {
        vec4 p = key_from_world * vec4(world, 1.0);
        if (p.z > 0.0) {
            vec4 t = texture(key_tex, vec2(p.x / p.z * key_k.x + key_k.z, p.y / p.z * key_k.y + key_k.w));
            if (t.a > 0.0 && p.z <= t.a * 1.01 + 1e-3 * object_size) {
                dark = t.rgb;
                rest = false;
            }
        }
    }
    if (rest) {
        vec4 q = contact_from_world * vec4(world, 1.0);
        if (q.z > 0.0) {
            vec4 c = texture(contact_tex, vec2(q.x / q.z * contact_k.x + contact_k.z, q.y / q.z * contact_k.y + contact_k.w));
            if (c.g > 0.0 && abs(q.z - c.g) < 0.05 * object_size) {
                dark = vec3(c.r);
            }
        }
    }
    dark = clamp(dark, 0.0, 1.0);
    // below 1e-3 the factor rounds to 1 (255) either way; pow(0, x) is undefined for x <= 0 only
    frag_color = vec4(pow(vec3(1.0) - dark, vec3(inv_gamma)), 1.0);
}
