#version 330 core
// The virtual objects: attributes 2–5 from RealtimeRenderer._vertex_extra; the per-vertex
// probe lookup (the paper's) when per_vertex == 1.
layout(location = 0) in vec3 position;
layout(location = 1) in vec3 normal;
layout(location = 2) in vec4 visibility;  // rgb: own occlusion of the ambient (1: none); a: u
layout(location = 3) in vec4 fill;        // rgb: the sun's light via nearby surfaces, per Pd; a: v
layout(location = 4) in vec4 offset;      // rgb: irradiance added to the ambient (frame's)
layout(location = 5) in vec4 rho_v;       // rgb: the vertex colour (linear; 1 without)
uniform mat4 clip_from_world;
uniform int per_vertex;
out vec3 v_pos;
out vec3 v_nrm;
out vec3 v_E;
out vec3 v_vis;
out vec3 v_fill;
out vec3 v_offset;
out vec2 v_uv;
out vec3 v_rho;

#include "probe_irradiance.glsl"

void main() {
    v_pos = position;
    v_nrm = normal;
    v_vis = visibility.rgb;
    v_fill = fill.rgb;
    v_offset = offset.rgb;
    v_uv = vec2(visibility.a, fill.a);
    v_rho = rho_v.rgb;
    v_E = per_vertex == 1 ? probe_irradiance(position, normalize(normal)) : vec3(0.0);
    gl_Position = clip_from_world * vec4(position, 1.0);
}
