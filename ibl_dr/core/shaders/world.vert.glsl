#version 330 core
// World-space meshes (ibl_dr.core.gl_draw.MeshBuffers locations): world position and normal
// passed on as v_world, v_normal; clip_from_world 4x4.
layout(location = 0) in vec3 position;
layout(location = 1) in vec3 normal;
uniform mat4 clip_from_world;
out vec3 v_world;
out vec3 v_normal;
void main() {
    v_world = position;
    v_normal = normal;
    gl_Position = clip_from_world * vec4(position, 1.0);
}
