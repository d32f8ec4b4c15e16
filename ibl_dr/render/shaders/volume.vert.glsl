#version 330 core
// Shadow-volume triangles in homogeneous coordinates (w = 0 at infinity, Everitt & Kilgard 2002).
layout(location = 0) in vec4 position;   // homogeneous, w = 0 at infinity
uniform mat4 clip_from_world;
void main() { gl_Position = clip_from_world * position; }
