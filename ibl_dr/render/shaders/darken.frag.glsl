#version 330 core
// The real surfaces' darkening factor k (ibl_dr.render.darkening): the paper's Pa/(Pa + Pd)
// or the normal-aware 1 − a·a_share − d_share, hard (by stencil state) or soft (f_tex).
in vec3 v_world;
in vec3 v_normal;
uniform int mode;               // 0: normal-aware, 1: paper
uniform int use_shadow_map;     // 1: darken only where the virtual shadow map says shadowed
uniform int state;              // 0: in the objects' sun shadow; 1: sunlit; 2: no sun
uniform int occlusion_on;       // 1: remove the objects' sky occlusion from the ambient
uniform sampler2D ao_tex;       // the objects' occlusion a (RGB), row 0 at the bottom
uniform int soft;               // 1: the sun samples' means from f_tex, every real pixel
uniform sampler2D f_tex;        // f_r (alpha), f_v (red), at the framebuffer's size
uniform sampler2D b_tex;        // camera-space sun-bounce basis b (RGB) of the current sun
uniform vec3 Pa;
uniform vec3 Pd;
uniform vec3 light_dir;
uniform sampler2D c_tex;        // camera G-buffer sky weight c (RGB), row 0 at the bottom
uniform vec2 viewport;
uniform float sm_normal_offset;
out vec4 frag;

#include "shadow_map.glsl"

// the shares of the light without the objects, B = amb + fr·direct, that are the ambient's
// and the (whole) sun's
void shares(vec3 amb, vec3 direct, float fr, out vec3 a_share, out vec3 d_share) {
    vec3 B = amb + fr * direct;
    vec3 on = step(vec3(1e-30), B);
    a_share = mix(vec3(1.0), amb / max(B, vec3(1e-30)), on);
    d_share = on * direct / max(B, vec3(1e-30));
}

void main() {
    vec3 n = normalize(v_normal);
    if (!gl_FrontFacing) n = -n;
    float nl = dot(n, light_dir);
    vec2 uv = gl_FragCoord.xy / viewport;
    vec3 ao = occlusion_on == 1 ? texture(ao_tex, uv).rgb : vec3(0.0);
    if (soft == 1) {  // the mean over the sun samples of the k below
        vec4 f = texture(f_tex, uv);  // f_r: outside the real volumes; f_v: in the objects'
        if (f.r == 0.0 && all(equal(ao, vec3(0.0)))) { frag = vec4(1.0, 1.0, 1.0, 0.0); return; }
        if (mode == 1) {
            frag = vec4(1.0 - (nl > 0.0 ? f.r : 0.0) * Pd / max(Pa + Pd, vec3(1e-30)), 0.0);
            return;
        }
        vec3 a_share, d_share;
        shares(texture(c_tex, uv).rgb * Pa + texture(b_tex, uv).rgb * Pd, Pd * max(nl, 0.0),
               f.a, a_share, d_share);
        frag = vec4(1.0 - ao * a_share - f.r * d_share, 0.0);
        return;
    }
    vec3 q = v_world + sm_normal_offset * n;
    int st = state;
    if (st != 2 && nl <= 0.0) st = 2;  // facing away from the sun: ambient light only
    if (st == 0 && use_shadow_map == 1 && (sm_lit(0, q) > 0.5 || sm_lit(1, q) < 0.5)) discard;
    if (st == 1 && use_shadow_map == 1 && sm_lit(0, q) < 0.5 && sm_lit(1, q) > 0.5) discard;
    if (st != 0 && all(equal(ao, vec3(0.0)))) discard;  // nothing to change
    vec3 k;
    if (mode == 1) {
        k = Pa / max(Pa + Pd, vec3(1e-30));
    } else {
        // the light a blocked sun leaves: sky (c·Pa) and the sun's bounce off the scene (b·Pd)
        vec3 amb = texture(c_tex, uv).rgb * Pa + texture(b_tex, uv).rgb * Pd;
        vec3 direct = Pd * max(nl, 0.0);
        vec3 a_share, d_share;  // the real scene leaves all of the sun or none, by the state
        shares(amb, direct, st == 2 ? 0.0 : 1.0, a_share, d_share);
        if (st == 0)  // the sun blocked, and the hidden sky
            k = 1.0 - ao * a_share - d_share;
        else  // sunlit or real-shadowed: only the hidden sky
            k = 1.0 - ao * a_share;
    }
    frag = vec4(k, 0.0);
}
