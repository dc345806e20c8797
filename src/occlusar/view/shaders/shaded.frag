#version 330 core
// Base colour (factor x texture x vertex colour), as pyrender's flat.frag; with OCCLUSAR_LAMBERT a key
// light from the camera plus ambient: colour = base * (OCCLUSAR_AMBIENT + OCCLUSAR_KEY * |n . view axis|).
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
    frag_color = clamp(base_color, 0.0, 1.0);
}
