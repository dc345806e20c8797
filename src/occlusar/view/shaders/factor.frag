#version 330 core
// The factor a frame is multiplied by where the virtual objects shadow the real scene (composite.shadows,
// `ShadowMaps.darkening`): the pixel's surface point looked up, bilinearly, in the key light's map (the
// whole darkening of the surface that light sees, its depth) and, where that map does not see the point,
// in the contact map (darkening, surface depth); written as 1 - darkening, gamma-encoded. CONTACT_ONLY (no
// key map): the key's lookup is not compiled (llvmpipe would run it for every pixel, its result unused).

#ifndef CONTACT_ONLY
in vec3 key_point;  // the pixel's surface point in the key map's camera frame
#endif
in vec3 contact_point;  // and in the contact map's

#ifndef CONTACT_ONLY
uniform int has_key;
uniform vec4 key_k;  // fx, fy, cx, cy of the key map's camera, divided by the map's side
uniform sampler2D key_tex;  // rgb: darkening, a: surface depth (0 = none)
#endif
uniform vec4 contact_k;
uniform sampler2D contact_tex;  // r: darkening, g: surface depth (0 = none)
uniform float object_size;
uniform float inv_gamma;

out vec4 frag_color;

void main()
{
    vec3 dark = vec3(0.0);
    bool rest = true;
#ifndef CONTACT_ONLY
    vec3 p = key_point;
    if (has_key != 0 && p.z > 0.0) {
        vec4 t = texture(key_tex, p.xy / p.z * key_k.xy + key_k.zw);
        if (t.a > 0.0 && p.z <= t.a * 1.01 + 1e-3 * object_size) {
            dark = t.rgb;
            rest = false;
        }
    }
#endif
    vec3 q = contact_point;
    if (rest && q.z > 0.0) {
        vec4 c = texture(contact_tex, q.xy / q.z * contact_k.xy + contact_k.zw);
        if (c.g > 0.0 && abs(q.z - c.g) < 0.05 * object_size) {
            dark = vec3(c.r);
        }
    }
    // at or below 1e-3 the factor rounds to 1 (255): the gamma only above (most pixels darken by nothing)
    if (any(greaterThan(dark, vec3(1e-3)))) {
        frag_color = vec4(pow(vec3(1.0) - clamp(dark, 0.0, 1.0), vec3(inv_gamma)), 1.0);
    } else {
        frag_color = vec4(1.0);
    }
}
