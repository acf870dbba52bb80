// The content and the thaumatrope's additional cue (another classification, no probes) along
// the same samples, so the expensive part, the trilinear fetch, is shared.

// Where the march stops: the cue has no probes, it goes on to the exit.
float march_end(float t_exit, float t_content_stop) { return t_exit + end_tolerance; }

// Whether the ray still takes samples: the cue is open, or the content is and has not ended.
bool marching(vec4 acc, vec4 acc_cue, float t_end, float t_content_stop) {
    return acc_cue.a < termination_opacity || (acc.a < termination_opacity && t_end <= t_content_stop);
}

// Composites one step front to back into each image still open.
void composite(inout vec4 acc, inout vec4 acc_cue, vec2 lit, float front, float back, float t_end, float t_content_stop) {
    if (acc.a < termination_opacity && t_end <= t_content_stop)
        acc += (1.0 - acc.a) * classify(classification, lit.x, front, back);
    if (acc_cue.a < termination_opacity)
        acc_cue += (1.0 - acc_cue.a) * classify(cue_classification, lit.y, front, back);
}

// Composites a part of a step into the content (`content`) and the cue (`cue`) where still open.
void composite_part(inout vec4 acc, inout vec4 acc_cue, vec2 lit, float front, float back, float fraction,
                    bool content, bool cue) {
    if (content && acc.a < termination_opacity)
        acc += (1.0 - acc.a) * classify_part(classification, lit.x, front, back, fraction);
    if (cue && acc_cue.a < termination_opacity)
        acc_cue += (1.0 - acc_cue.a) * classify_part(cue_classification, lit.y, front, back, fraction);
}

void write_cue(vec4 acc_cue) { out_cue = acc_cue; }
