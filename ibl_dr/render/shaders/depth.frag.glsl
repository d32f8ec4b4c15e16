#version 330 core
// No colour output: the depth, shadow-volume and stencil-quad passes.
void main() {}
