/* One jittered sample folded into the running mean of a frame's samples (engine/frame.py
 * FrameRenderer.accumulate), as progressive.SampleMean does on the CPU: the first sample is copied,
 * colour and depth (the mean keeps the first sample's depth: an average would mix a missed ray's far
 * depth with a hit's), each later one moves the premultiplied colour by (sample - mean) / n. */
void main()
{
  ivec2 texel = ivec2(gl_FragCoord.xy);
  vec4 color = texelFetch(sample_color, texel, 0);
#ifdef FIRST
  out_color = color;
  out_depth = texelFetch(sample_depth, texel, 0);
#else
  vec4 mean = texelFetch(prev_mean, texel, 0);
  out_color = mean + (color - mean) / count;
#endif
}
