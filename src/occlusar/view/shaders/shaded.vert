#version 330 core
// occlusar's one shader for pyrender's FLAT pass (see occlusar/render/offscreen.py): positions,
// optional normals / texture coordinates / vertex colours; normals go to the camera frame for the
// key light that shines from the camera.
layout(location = 0) in vec3 position;
#ifdef NORMAL_LOC
layout(location = NORMAL_LOC) in vec3 normal;
#endif
#ifdef TEXCOORD_0_LOC
layout(location = TEXCOORD_0_LOC) in vec2 texcoord_0;
#endif
#ifdef COLOR_0_LOC
layout(location = COLOR_0_LOC) in vec4 color_0;
#endif
layout(location = INST_M_LOC) in mat4 inst_m;

uniform mat4 M;
uniform mat4 V;
uniform mat4 P;

#ifdef NORMAL_LOC
out vec3 view_normal;
#endif
#ifdef OCCLUSAR_LIT
out vec3 world_normal;
out vec3 world_position;
out vec3 world_eye;
#endif
#ifdef TEXCOORD_0_LOC
out vec2 uv_0;
#endif
#ifdef COLOR_0_LOC
out vec4 color_multiplier;
#endif

void main()
{
    mat4 VM = V * M * inst_m;
    gl_Position = P * VM * vec4(position, 1.0);
#ifdef NORMAL_LOC
    view_normal = transpose(inverse(mat3(VM))) * normal;
#endif
#ifdef OCCLUSAR_LIT
    mat4 WM = M * inst_m;
#ifdef NORMAL_LOC
    world_normal = transpose(inverse(mat3(WM))) * normal;
#else
    world_normal = vec3(0.0, 0.0, 1.0);
#endif
    world_position = (WM * vec4(position, 1.0)).xyz;
    world_eye = inverse(V)[3].xyz;
#endif
#ifdef TEXCOORD_0_LOC
    uv_0 = texcoord_0;
#endif
#ifdef COLOR_0_LOC
    color_multiplier = color_0;
#endif
}
