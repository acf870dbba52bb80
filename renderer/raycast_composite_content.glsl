// The content alone: one classification, stopping at the first probe.

// Where the march stops: where the content does.
float march_end(float t_exit, float t_content_stop) { return t_content_stop; }

// Whether the ray still takes samples (acc_cue, t_end and t_content_stop are unused).
bool marching(vec4 acc, vec4 acc_cue, float t_end, float t_content_stop) { return acc.a < termination_opacity; }

// Composites one step front to back; `marching` holds, so the content is still open.
void composite(inout vec4 acc, inout vec4 acc_cue, vec2 lit, float front, float back, float t_end, float t_content_stop) {
    acc += (1.0 - acc.a) * classify(classification, lit.x, front, back);
}

// Composites a part of a step into the content, if `content` and still open (`cue` is unused).
void composite_part(inout vec4 acc, inout vec4 acc_cue, vec2 lit, float front, float back, float fraction,
                    bool content, bool cue) {
    if (content && acc.a < termination_opacity)
        acc += (1.0 - acc.a) * classify_part(classification, lit.x, front, back, fraction);
}

// No cue image.
void write_cue(vec4 acc_cue) {}
