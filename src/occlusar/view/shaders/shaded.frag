#version 330 core
// Base colour (factor x texture x vertex colour), as pyrender's flat.frag; with OCCLUSAR_LAMBERT a key
// light from the camera plus ambient: colour = base * (OCCLUSAR_AMBIENT + OCCLUSAR_KEY * |n . view axis|).
// With OCCLUSAR_LIT a world-frame light (occlusar.light.shading.ShaderLight): linear base colour x (ambient
// SH(n) + key radiance x max(0, n . l) x falloff) plus a Blinn-Phong highlight, gamma-encoded again.
// A depth-mask material (base colour 0, alpha 0) writes transparent black and only depth.
struct Material {
    vec3 emissive_factor;
#ifdef USE_METALLIC_MATERIAL
    vec4 base_color_factor;
#endif
#ifdef USE_GLOSSY_MATERIAL
    vec4 diffuse_factor;
#endif
#ifdef HAS_BASE_COLOR_TEX
    sampler2D base_color_texture;
#endif
#ifdef HAS_DIFFUSE_TEX
    sampler2D diffuse_texture;
#endif
};
uniform Material material;

#ifdef NORMAL_LOC
in vec3 view_normal;
#endif
#ifdef TEXCOORD_0_LOC
in vec2 uv_0;
#endif
#ifdef COLOR_0_LOC
in vec4 color_multiplier;
#endif
#ifdef OCCLUSAR_LIT
in vec3 world_normal;
in vec3 world_position;
in vec3 world_eye;
#endif

out vec4 frag_color;

void main()
{
    vec4 base_color = vec4(1.0);
#ifdef USE_METALLIC_MATERIAL
    base_color = material.base_color_factor;
#endif
#ifdef USE_GLOSSY_MATERIAL
    base_color = material.diffuse_factor;
#endif
#ifdef HAS_BASE_COLOR_TEX
    base_color = base_color * texture(material.base_color_texture, uv_0);
#endif
#ifdef HAS_DIFFUSE_TEX
    base_color = base_color * texture(material.diffuse_texture, uv_0);
#endif
#ifdef COLOR_0_LOC
    base_color *= color_multiplier;
#endif
#ifdef OCCLUSAR_LAMBERT
#ifdef NORMAL_LOC
    float facing = abs(normalize(view_normal).z);
    base_color.rgb *= OCCLUSAR_AMBIENT + OCCLUSAR_KEY * facing;
#endif
#endif
#ifdef OCCLUSAR_LIT
    if (base_color.a > 0.0) {
        vec3 n = normalize(world_normal);
        vec3 e = normalize(world_eye - world_position);
        if (dot(n, e) < 0.0) n = -n;  // the side the camera sees
        vec3 albedo = pow(max(base_color.rgb, vec3(0.0)), vec3(OCCLUSAR_GAMMA));
        vec3 amb = OCCLUSAR_SH0 * 0.282095 + OCCLUSAR_SH1 * (0.488603 * n.y) + OCCLUSAR_SH2 * (0.488603 * n.z)
                 + OCCLUSAR_SH3 * (0.488603 * n.x) + OCCLUSAR_SH4 * (1.092548 * n.x * n.y)
                 + OCCLUSAR_SH5 * (1.092548 * n.y * n.z) + OCCLUSAR_SH6 * (0.315392 * (3.0 * n.z * n.z - 1.0))
                 + OCCLUSAR_SH7 * (1.092548 * n.x * n.z) + OCCLUSAR_SH8 * (0.546274 * (n.x * n.x - n.y * n.y));
        vec3 lin = albedo * max(amb, vec3(0.0));
#ifdef OCCLUSAR_KEY_RADIANCE
#ifdef OCCLUSAR_KEY_POSITION
        vec3 to_key = OCCLUSAR_KEY_POSITION - world_position;
        float fall = OCCLUSAR_KEY_REFERENCE * OCCLUSAR_KEY_REFERENCE / max(dot(to_key, to_key), 1e-6);
        vec3 l = normalize(to_key);
#else
        float fall = 1.0;
        vec3 l = OCCLUSAR_KEY_DIRECTION;
#endif
        float c = max(dot(n, l), 0.0);
        vec3 key = OCCLUSAR_KEY_RADIANCE * fall;
        lin += albedo * key * c;
        if (c > 0.0) {
            vec3 h = normalize(l + e);
            lin += OCCLUSAR_SPECULAR * pow(max(dot(n, h), 0.0), OCCLUSAR_SHININESS) * key;
        }
#endif
        base_color.rgb = pow(clamp(lin, 0.0, 1.0), vec3(1.0 / OCCLUSAR_GAMMA));
    }
#endif
    frag_color = clamp(base_color, 0.0, 1.0);
}
