// Irradiance E(p, n) from the probe grid's 3D textures (Jensen et al. 2006's irradiance volume).
// Texels hold v·Â_l·SH9_C[k]·L_k and v (ibl_dr.render.gpu_resources.ProbeTextures): the SH9
// constants are ibl_dr.core.envmap.SH9_C, folded in on upload, so y[k] below is the basis
// polynomial p_k of that module in its band order, and E = Σ_k y[k]·c_k / v.
uniform sampler3D probe_tex[7];
uniform vec3 probe_origin;    // m, probe (0, 0, 0)
uniform vec3 probe_spacing;   // m
uniform vec3 probe_shape;     // (nx, ny, nz)
vec3 probe_irradiance(vec3 p, vec3 n) {
    // grid coordinates clamped to the region; texture axes (s, t, r) = (z, y, x)
    vec3 u = clamp((p - probe_origin) / probe_spacing, vec3(0.0), probe_shape - 1.0);
    vec3 tc = (u.zyx + 0.5) / probe_shape.zyx;
    vec4 t0 = texture(probe_tex[0], tc), t1 = texture(probe_tex[1], tc);
    vec4 t2 = texture(probe_tex[2], tc), t3 = texture(probe_tex[3], tc);
    vec4 t4 = texture(probe_tex[4], tc), t5 = texture(probe_tex[5], tc);
    vec4 t6 = texture(probe_tex[6], tc);
    float c[28] = float[28](t0.x, t0.y, t0.z, t0.w, t1.x, t1.y, t1.z, t1.w, t2.x, t2.y, t2.z,
                            t2.w, t3.x, t3.y, t3.z, t3.w, t4.x, t4.y, t4.z, t4.w, t5.x, t5.y,
                            t5.z, t5.w, t6.x, t6.y, t6.z, t6.w);
    float wsum = c[27];
    float y[9] = float[9](1.0, n.y, n.z, n.x, n.x * n.y, n.y * n.z, 3.0 * n.z * n.z - 1.0,
                          n.x * n.z, n.x * n.x - n.y * n.y);
    vec3 E = vec3(0.0);
    for (int k = 0; k < 9; ++k) E += y[k] * vec3(c[3 * k], c[3 * k + 1], c[3 * k + 2]);
    return E / wsum;
}
