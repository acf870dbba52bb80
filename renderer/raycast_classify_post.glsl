// Post-classified: each sample looked up in an N x 1 table (colour, step-corrected opacity).

// A sample at t is the point t: its segment has no length.
float segment_length_mm() { return 0.0; }

// Samples an empty-space jump may skip, given the steps to the empty cube's exit: those before
// it and the one on it (a point on the exit face of empty bricks sees nothing).
float skippable_steps(float steps_to_exit) { return floor(steps_to_exit) + 1.0; }

// The value a run of samples starts from: none, a point has no front.
float segment_front(vec3 p) { return 0.0; }

// Associated colour and opacity of the sample `back`, lit by `light`; `front` is unused.
vec4 classify(sampler2D table, float light, float front, float back) {
    vec4 entry = textureLod(table, vec2(back, 0.5), 0.0);
    return vec4(entry.rgb * entry.a * light, entry.a);
}

// A point has no parts: the march takes none (segment_length_mm() is 0).
vec4 classify_part(sampler2D table, float light, float front, float back, float fraction) { return vec4(0.0); }
