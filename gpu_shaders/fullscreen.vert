/* One triangle that covers the viewport; the fragment shader works from gl_FragCoord. */
void main()
{
  gl_Position = vec4(pos, 0.0, 1.0);
}
