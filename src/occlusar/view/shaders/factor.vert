#version 330 core
// The shadows' darkening factor drawn on the scene mesh (`gl.ArrayRenderer.render_factor`): each vertex
// carried into the key light's and the contact map's cameras (affine in the position: interpolated per pixel,
// perspective-correct, as the pixel's surface point would be carried there). The position is transformed as
// the depth-only shader transforms it (the same pixels covered).
layout(location = 0) in vec3 position;
layout(location = INST_M_LOC) in mat4 inst_m;

uniform mat4 P;
uniform mat4 V;
uniform mat4 M;
#ifndef CONTACT_ONLY
uniform mat4 key_from_world;
#endif
uniform mat4 contact_from_world;

#ifndef CONTACT_ONLY
out vec3 key_point;
#endif
out vec3 contact_point;

void main()
{
    vec4 w = M * inst_m * vec4(position, 1.0);
#ifndef CONTACT_ONLY
    key_point = (key_from_world * w).xyz;
#endif
    contact_point = (contact_from_world * w).xyz;
    mat4 light_matrix = P * V;
    gl_Position = light_matrix * M * inst_m * vec4(position, 1.0);
}
