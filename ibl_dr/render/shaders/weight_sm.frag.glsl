#version 330 core
// weight.frag.glsl where a shadow-map caster of the virtual set shades and the real set's map
// does not (the objects' shadow through the fallback maps).
in vec3 v_world;
in vec3 v_normal;
uniform float weight;
uniform float sm_normal_offset;
out vec4 frag;

#include "shadow_map.glsl"

void main() {
    vec3 n = normalize(v_normal);
    if (!gl_FrontFacing) n = -n;
    vec3 q = v_world + sm_normal_offset * n;
    if (sm_lit(0, q) > 0.5 || sm_lit(1, q) < 0.5) discard;
    frag = vec4(weight);
}
