/* Scene meshes for peeling: world-space positions and normals. */
void main()
{
  world_pos = pos;
  world_nor = nor;
  gl_Position = view_proj * vec4(pos, 1.0);
}
