// Unshaded: every sample fully lit.

// Light factors at p: x for the content, y for the cue.
vec2 light_factors(vec3 p) { return vec2(1.0); }
