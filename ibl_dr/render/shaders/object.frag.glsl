#version 330 core
// The virtual objects' ambient (pass_kind 0: ρ/π·E, α = 1) and sun (1: f·Pd·max(n·l, 0)·s,
// added, α kept); f = ρ/π plus an optional normalised Blinn-Phong lobe. ρ = albedo · vertex
// colour · base-colour texture (glTF's product; each 1 where the object has none).
in vec3 v_pos;
in vec3 v_nrm;
in vec3 v_E;
in vec3 v_vis;
in vec3 v_fill;
in vec3 v_offset;
in vec2 v_uv;
in vec3 v_rho;
uniform int sun_fill_on;      // the sun's light via nearby surfaces on the ambient pass
uniform int per_vertex;
uniform int pass_kind;        // 0: ambient, 1: sun
uniform vec3 albedo;          // ρ, or the material's factor
uniform int textured;         // 1: multiply by base_tex at v_uv
uniform sampler2D base_tex;   // linear base colour, bilinear, repeating
uniform vec3 Pd;              // sun irradiance (normal incidence)
uniform vec3 light_dir;       // l, unit, toward the sun
uniform float sm_normal_offset;
uniform vec3 eye;             // camera position, m
uniform float ks;             // specular albedo (0: diffuse only)
uniform float shininess;      // Blinn-Phong exponent
out vec4 frag;

#include "probe_irradiance.glsl"

#include "shadow_map.glsl"

void main() {
    vec3 n = normalize(v_nrm);
    if (!gl_FrontFacing) n = -n;
    vec3 rho = albedo * v_rho;
    if (textured == 1) rho *= texture(base_tex, v_uv).rgb;
    if (pass_kind == 0) {
        vec3 E = (per_vertex == 1 ? v_E : probe_irradiance(v_pos, n)) * v_vis;
        if (sun_fill_on == 1) E += Pd * v_fill;
        E += v_offset;
        frag = vec4(rho / 3.14159265358979 * E, 1.0);
    } else {
        float nl = max(dot(n, light_dir), 0.0);
        vec3 q = v_pos + sm_normal_offset * n;
        float s = sm_lit(0, q) * sm_lit(1, q);
        vec3 f = rho / 3.14159265358979;
        if (ks > 0.0 && nl > 0.0) {  // normalised Blinn-Phong lobe
            vec3 h = normalize(light_dir + normalize(eye - v_pos));
            f += vec3(ks * (shininess + 8.0) / (8.0 * 3.14159265358979)
                      * pow(max(dot(n, h), 0.0), shininess));
        }
        frag = vec4(f * Pd * (nl * s), 0.0);
    }
}
