#version 330 core
// The normal env map's cube faces: a white two-sided Lambertian lit by three coloured
// directional lights (one per axis), no ambient; alpha 1 marks coverage.
in vec3 v_world;
in vec3 v_normal;
uniform vec3 eye;
uniform vec3 light_dir[3];    // unit, toward the light
uniform vec3 light_color[3];  // intensity 1 per channel
out vec4 frag;
void main() {
    vec3 n = normalize(v_normal);
    if (dot(n, v_world - eye) > 0.0) n = -n;  // two-sided: face the viewer
    vec3 c = vec3(0.0);
    for (int k = 0; k < 3; ++k) c += light_color[k] * max(dot(n, light_dir[k]), 0.0);
    frag = vec4(c, 1.0);  // white Lambertian, no ambient; alpha 1 marks coverage
}
