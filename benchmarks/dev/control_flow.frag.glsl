#version 430
// What a branch and an idle lane cost on this GL (benchmarks/dev/control_flow.py). Each fragment
// marches `sample_count` filtered fetches through an R32F 3D texture, as throughput.frag.glsl
// does along x, and accumulates them. The driver prepends one case after the version line:
//   BRANCH_NEVER   per sample, a branch no lane takes (value < branch_threshold, 0 in the
//                  benchmark), holding EXTRA_FETCHES more fetches
//   BRANCH_ALWAYS  the same work behind a branch every lane takes
//   LOOP_NEVER     the same work in a loop no lane enters (while value < branch_threshold)
//   IDLE_LANES     no branch; fragments in columns 2 and 3 of every 4 (one of the two 2x2
//                  quads of each 8-lane group) stop after one sample while the rest go on
// and none for the baseline.

#define EXTRA_FETCHES 4

uniform sampler3D volume_values;   // R32F, values in [0, 1), linear, clamped to edge
uniform vec2 image_size_px;
uniform int sample_count;
uniform float step;                // texture units between a ray's samples
uniform float branch_threshold;    // BRANCH_NEVER, LOOP_NEVER: 0 (no value is below it); the tests raise it

out vec4 out_colour;

void main() {
    vec2 pixel = gl_FragCoord.xy / image_size_px;
    vec3 origin = vec3(0.0, 0.05 + 0.9 * pixel);
    vec3 dir = normalize(vec3(1.0, 0.2 * (pixel - 0.5)));
    int trips = sample_count;
#ifdef IDLE_LANES
    if ((int(gl_FragCoord.x) & 2) != 0) trips = min(sample_count, 1);
#endif
    float acc = 0.0;
    for (int k = 0; k < trips; ++k) {
        vec3 p = origin + (float(k) + 0.5) * step * dir;
        float value = textureLod(volume_values, p, 0.0).r;
        acc += value;
#if defined(BRANCH_NEVER) || defined(BRANCH_ALWAYS)
#ifdef BRANCH_NEVER
        if (value < branch_threshold) {
#else
        if (value >= 0.0) {
#endif
            for (int extra = 1; extra <= EXTRA_FETCHES; ++extra)
                acc += textureLod(volume_values, p + float(extra) * step * dir.zxy, 0.0).r;
        }
#endif
#ifdef LOOP_NEVER
        while (value < branch_threshold) {
            for (int extra = 1; extra <= EXTRA_FETCHES; ++extra)
                acc += textureLod(volume_values, p + float(extra) * step * dir.zxy, 0.0).r;
            value += 1.0;
        }
#endif
    }
    out_colour = vec4(acc);
}
