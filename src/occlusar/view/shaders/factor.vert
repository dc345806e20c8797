#version 330 core
// The shadows' darkening factor drawn on the scene mesh (`gl.ArrayRenderer.render_factor`): the surface
// point of each pixel, world frame, for the fragment shader's lookups. The position is transformed as the
// depth-only shader transforms it (the same pixels covered).
layout(location = 0) in vec3 position;
layout(location = INST_M_LOC) in mat4 inst_m;

uniform mat4 P;
uniform mat4 V;
uniform mat4 M;

out vec3 world;

void main()
{
    vec4 w = M * inst_m * vec4(position, 1.0);
    world = w.xyz;
    mat4 light_matrix = P * V;
    gl_Position = light_matrix * M * inst_m * vec4(position, 1.0);
}
