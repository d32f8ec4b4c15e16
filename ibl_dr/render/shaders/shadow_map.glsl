// Shadow-map test of the casters that are not closed (0: virtual set, 1: real set); 1 = lit.
uniform sampler2D sm_tex[2];      // 0: virtual casters, 1: real casters
uniform mat4 sm_from_world[2];    // to [0, 1]^3 of each map
uniform int sm_on[2];
uniform float sm_bias;            // in map depth units
float sm_lit(int k, vec3 p) {
    if (sm_on[k] == 0) return 1.0;
    vec4 q = sm_from_world[k] * vec4(p, 1.0);
    if (any(lessThan(q.xy, vec2(0.0))) || any(greaterThan(q.xy, vec2(1.0)))) return 1.0;
    float d = k == 0 ? texture(sm_tex[0], q.xy).r : texture(sm_tex[1], q.xy).r;
    return clamp(q.z, 0.0, 1.0) - sm_bias > d ? 0.0 : 1.0;
}
