#version 330 core
// A sun sample's share `weight` onto the channels the colour mask lets through (f_r: alpha,
// f_v: red); no discard, so the stencil test may run before it (llvmpipe).
uniform float weight;
out vec4 frag;
void main() { frag = vec4(weight); }
