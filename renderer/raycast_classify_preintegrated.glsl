// Pre-integrated: each segment (front, back) of one step looked up in an N x N table.

// A sample at t closes the segment ending at t + step.
float segment_length_mm() { return step_mm; }

// Samples an empty-space jump may skip, given the steps to the empty cube's exit: the segments
// that end before it.
float skippable_steps(float steps_to_exit) { return floor(steps_to_exit); }

// The value a run of samples starts from: its first segment's front.
float segment_front(vec3 p) { return sample_value(p); }

// Associated colour and opacity of the segment (front, back), lit by `light`.
vec4 classify(sampler2D table, float light, float front, float back) {
    vec4 segment = textureLod(table, vec2(front, back), 0.0);
    segment.rgb *= light;
    return segment;
}

// The same for a part of a step (the ray's ends): `fraction` of the segment's length, its
// opacity corrected to that length (a whole segment's transmittance taken as at least 1e-6,
// so that float rounding of an opaque entry does not decide the part's), its colour in
// proportion (exact for one colour).
vec4 classify_part(sampler2D table, float light, float front, float back, float fraction) {
    vec4 segment = textureLod(table, vec2(front, back), 0.0);
    float alpha = 1.0 - pow(max(1.0 - segment.a, 1e-6), fraction);
    segment.rgb *= (segment.a > 0.0 ? alpha / segment.a : fraction) * light;
    return vec4(segment.rgb, alpha);
}
