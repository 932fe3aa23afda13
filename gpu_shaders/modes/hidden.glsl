/* Hidden: the region draws nothing (carving), keeps no state, has no finish. The numpy twin is
 * reference/modes/hidden.py. */

bool hidden_sees(Style s, vec2 min_max)
{
  return false;
}

bool hidden_visible(Style s, float v)
{
  return false;
}

float hidden_accumulate(inout Composite acc, Style s, float v, Sample x)
{
  return 0.0;
}

bool hidden_stops_on_opacity(Style s)
{
  return true;
}
