#version 430
// Front-to-back emission-absorption ray march (paper Eq. 1), one ray per pixel.
// Textures are read with textureLod (level 0): implicit derivatives, which a software
// rasteriser computes per quad, are never needed. renderer/reference.py is the float64 twin
// of this file. This file is the march every mode shares; raycast.py (fragment_source) puts
// one piece per stage, raycast_<stage>_<mode>.glsl, in place of the placeholder line below, each
// defining that stage's functions:
//   classify   (post, preintegrated): segment_length_mm(), skippable_steps(steps_to_exit),
//              segment_front(p), classify(table, light, front, back),
//              classify_part(table, light, front, back, fraction)
//   light      (none, occlusion): light_factors(p)
//   composite  (content, with_cue): march_end(t_exit, t_content_stop),
//              marching(acc, acc_cue, t_end, t_content_stop),
//              composite(acc, acc_cue, lit, front, back, t_end, t_content_stop),
//              composite_part(acc, acc_cue, lit, front, back, fraction, content, cue), write_cue(acc_cue)
//   count      (none, samples): count_brick_test(), count_sample(lit, front, back), write_counts()
// A mode is chosen when the program is assembled, so each combination compiles to its own
// straight code, without a branch on a mode. "#define CUT_COUNT n" and "#define PROBE_COUNT n"
// fix the loops over cuts and probes at compile time (a loop over a uniform count costs per
// pixel even when the count is zero).

uniform sampler3D volume_values;     // windowed values in [0, 1], linear filtering
uniform sampler2D classification;    // N x 1 (colour, step-corrected opacity) or N x N pre-integrated
uniform usampler3D empty_distance;   // per ray octant and brick: side of the empty cube ahead, 0 if visible
uniform sampler3D light_occlusion;   // gradient-free shading: 0 = fully lit; with the cue: .g the cue's
uniform sampler2D cue_classification;   // with the cue: the cue's table, same layout

uniform mat4 world_to_texture;
uniform vec3 eye_world;
uniform vec2 screen_size_mm;
uniform vec2 image_size_px;
uniform float screen_z_mm;
uniform float step_mm;
uniform int max_steps;
uniform float termination_opacity;
uniform ivec3 volume_dims;
uniform int brick_size;
uniform int jitter_seed;             // < 0: no jitter, samples at grid_offset
uniform float grid_offset;           // 0.5 (midpoints) post-classified, 0.0 pre-integrated
uniform float end_tolerance;         // a sample this far past the end still counts
uniform float ambient;
uniform float diffuse;
uniform vec3 light_offset;           // texture space: a sample at p reads the light at p + light_offset (receiver bias)
uniform vec4 cut_planes[4];          // world normal, offset: dot(n, x) + w > 0 is removed
uniform vec4 probe_spheres[2];       // world centre, radius
uniform vec3 probe_colours[2];

layout(location = 0) out vec4 out_colour;  // associated colour, opacity
layout(location = 1) out vec2 out_probe;   // probe id (1 red, 2 green), its visibility
layout(location = 2) out vec4 out_cue;     // with the cue: the cue's associated colour, opacity

uint pcg_hash(uint v) {
    uint state = v * 747796405u + 2891336453u;
    uint word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

float pixel_jitter() {
    if (jitter_seed < 0) return grid_offset;
    uvec2 pixel = uvec2(gl_FragCoord.xy);
    uint h = pcg_hash(pixel.x ^ pcg_hash(pixel.y ^ pcg_hash(uint(jitter_seed))));
    return float(h >> 8u) / 16777216.0;
}

float sample_value(vec3 p) { return textureLod(volume_values, p, 0.0).r; }

// Ray parameter where the ray leaves the cube of `side` bricks that has `brick` as its corner
// and extends along the ray's octant, in brick coordinates (ray ob + t db, see main). Bricks lie
// on the trilinear cells: brick b spans voxel coordinates [b B, (b + 1) B] between voxel centres,
// the first reaching down to the box face (renderer/march.py: brick_bounds); past the grid
// there is no brick, so nothing to see.
float bricks_exit(ivec3 brick, int side, bvec3 backwards, vec3 ob, vec3 db_inv) {
    vec3 ahead = vec3(brick + side);
    vec3 behind = vec3(brick + 1 - side);
    behind = mix(behind, vec3(-1.0), lessThanEqual(behind, vec3(0.0)));  // the box face is at -0.5 / B
    vec3 t_out = (mix(ahead, behind, backwards) - ob) * db_inv;
    return min(min(t_out.x, t_out.y), t_out.z);
}

$pieces

// The index of a ray's last whole segment, for a march that ends at `t_end` (tolerance
// included): the largest k whose segment, from t_box + (k + jitter) step, ends by `t_end`,
// computed as the march computes it.
float last_segment(float t_end, float t_box, float jitter) {
    float k = floor((t_end - t_box) / step_mm - jitter) - 1.0;
    if (t_box + (k + 1.0 + jitter) * step_mm + step_mm <= t_end) k += 1.0;
    if (t_box + (k + jitter) * step_mm + step_mm > t_end) k -= 1.0;
    return k;
}

// A segment's parts at the ray's ends (segments only: a point has none): from `t_from` to
// `t_to`, each image (the content ends at `content_to`, the cue at `to`) to its own end.
void composite_ends(inout vec4 acc, inout vec4 acc_cue, vec3 o, vec3 d, float t_from, float t_to, float content_to) {
    vec4 closed = vec4(1.0);  // an image already closed: composite_part leaves it alone
    float front = sample_value(o + t_from * d);
    if (t_to > t_from) {
        vec2 lit = light_factors(o + 0.5 * (t_from + t_to) * d);  // a part's light: at its midpoint
        composite_part(acc, acc_cue, lit, front, sample_value(o + t_to * d), (t_to - t_from) / step_mm,
                       content_to == t_to, true);
    }
    if (content_to != t_to && content_to > t_from) {
        vec2 lit = light_factors(o + 0.5 * (t_from + content_to) * d);
        composite_part(acc, closed, lit, front, sample_value(o + content_to * d), (content_to - t_from) / step_mm,
                       true, false);
    }
}

void main() {
    vec2 pixel = gl_FragCoord.xy / image_size_px;              // (0, 0) bottom left
    vec3 screen_point = vec3((pixel - 0.5) * screen_size_mm, screen_z_mm);
    vec3 dir = normalize(screen_point - eye_world);

    vec3 o = (world_to_texture * vec4(eye_world, 1.0)).xyz;
    vec3 d = (world_to_texture * vec4(dir, 0.0)).xyz;
    vec3 d_inv = 1.0 / d;
    vec3 t0 = (vec3(0.0) - o) * d_inv;
    vec3 t1 = (vec3(1.0) - o) * d_inv;
    vec3 t_min = min(t0, t1), t_max = max(t0, t1);
    float t_box = max(max(max(t_min.x, t_min.y), t_min.z), 0.0);
    float t_exit = min(min(t_max.x, t_max.y), t_max.z);
    float t_enter = t_box;
    for (int c = 0; c < CUT_COUNT; ++c) {
        float start = dot(cut_planes[c].xyz, eye_world) + cut_planes[c].w;
        float denom = dot(cut_planes[c].xyz, dir);
        if (denom > 0.0) t_exit = min(t_exit, -start / denom);
        else if (denom < 0.0) t_enter = max(t_enter, -start / denom);
        else if (start > 0.0) t_exit = -1.0 / 0.0;
    }
    float t_probe = 1.0 / 0.0;
    int probe = -1;
    for (int s = 0; s < PROBE_COUNT; ++s) {
        vec3 oc = eye_world - probe_spheres[s].xyz;
        float b = dot(dir, oc);
        float disc = b * b - (dot(oc, oc) - probe_spheres[s].w * probe_spheres[s].w);
        if (disc < 0.0) continue;
        float root = sqrt(disc);
        float t_hit = (-b - root >= 0.0) ? -b - root : -b + root;
        if (t_hit >= 0.0 && t_hit < t_probe) { t_probe = t_hit; probe = s; }
    }
    float t_content_stop = min(t_exit, t_probe) + end_tolerance;
    float t_stop = march_end(t_exit, t_content_stop);

    float jitter = pixel_jitter();
    int k = int(max(ceil((t_enter - t_box) / step_mm - jitter), 0.0));
    int k_limit = k + max_steps;  // at most max_steps samples, as the reference takes
    float segment_mm = segment_length_mm();
    vec4 acc = vec4(0.0);
    vec4 acc_cue = vec4(0.0);
    float t = t_box + (float(k) + jitter) * step_mm;
    float front;
    // Segments run between samples; the ray's pieces before its first sample and after its
    // last are parts of a segment, composited at their length (pre-integrated only).
    float t_march_end = t_stop - end_tolerance;
    float t_content_end = t_content_stop - end_tolerance;
    if (segment_mm > 0.0 && t_march_end > t_enter)
        composite_ends(acc, acc_cue, o, d, t_enter, min(t, t_march_end), min(t, t_content_end));
    // The ray in brick coordinates: brick b spans [b, b + 1) along each axis.
    vec3 to_bricks = vec3(volume_dims) / float(brick_size);
    vec3 ob = o * to_bricks - 0.5 / float(brick_size);
    vec3 db = d * to_bricks;
    vec3 db_inv = 1.0 / db;
    // The octant's distances (renderer/march.py: octant_distances): channel octant % 4 of the
    // grid's first or second copy along x.
    bvec3 backwards = lessThan(db_inv, vec3(0.0));
    ivec3 bricks = textureSize(empty_distance, 0) / ivec3(2, 1, 1);
    ivec3 last_brick = bricks - 1;
    int octant = int(backwards.x) + 2 * int(backwards.y) + 4 * int(backwards.z);
    ivec3 octant_offset = ivec3((octant / 4) * bricks.x, 0, 0);
    int octant_channel = octant % 4;
    float per_step = 1.0 / step_mm;
    // Every loop condition is re-evaluated per lane and iteration, and every variable a loop
    // updates costs a masked select per iteration on llvmpipe: the loops keep as few as they can.
    // llvmpipe runs the body of every branch, and the first pass of every loop, whatever its
    // lanes decide (benchmarks/dev/control_flow.py); only a loop's later passes end once no lane is
    // in it. Hence two inner loops: jumps over empty space until the ray is in a brick that may
    // be visible, then that brick's samples. A jump pays for a brick test only, not for a masked
    // sample pass as well, and the lanes of a group leave the jumps together.
    while (k < k_limit && t + segment_mm <= t_stop && marching(acc, acc_cue, t + segment_mm, t_content_stop)) {
        float exit_t;
        bool jumped;
        do {
            // 0 if the brick holding the sample may be visible; else d: the cube of d bricks from
            // it along the ray's octant is empty. One exit serves both: the cube's, or the brick's own.
            count_brick_test();
            ivec3 brick = clamp(ivec3(floor(ob + t * db)), ivec3(0), last_brick);
            int empty = int(texelFetch(empty_distance, brick + octant_offset, 0)[octant_channel]);
            exit_t = bricks_exit(brick, max(empty, 1), backwards, ob, db_inv);
            float skipped = skippable_steps((exit_t - t) * per_step);
            jumped = empty > 0 && skipped >= 1.0;
            if (jumped) {
                k += int(skipped);
                t = t_box + (float(k) + jitter) * step_mm;
            }
        } while (jumped && k < k_limit && t + segment_mm <= t_stop);
        if (!(k < k_limit && t + segment_mm <= t_stop)) break;  // jumped past the end (a probe, a cut, the box)
        // The brick is visible (or too little of it is empty to skip a sample): take every
        // sample up to where the ray leaves it without testing again, as only a loop saves the
        // test (a texel fetch) on the samples that follow. A sample on the brick's
        // far face (to rounding) is taken here where a test would have looked up the next
        // brick: an extra sample of zero opacity at most, as neighbouring bricks share the
        // voxels of their common face. Ending on the brick index instead is exact and 4-7% slower.
        front = segment_front(o + t * d);  // the run's first segment starts here
        do {
            float t_end = t + segment_mm;
            vec3 p_end = o + t_end * d;
            float back = sample_value(p_end);
            vec2 lit = light_factors(o + (t + 0.5 * segment_mm) * d);  // a segment's light: at its midpoint
            count_sample(lit, front, back);
            composite(acc, acc_cue, lit, front, back, t_end, t_content_stop);
            front = back;
            k += 1;
            t = t_box + (float(k) + jitter) * step_mm;
        } while (k < k_limit && t + segment_mm <= t_stop && t <= exit_t && marching(acc, acc_cue, t + segment_mm, t_content_stop));
    }
    if (segment_mm > 0.0) {
        float first = max(ceil((t_enter - t_box) / step_mm - jitter), 0.0);
        float march_last = last_segment(t_stop, t_box, jitter);
        float content_last = last_segment(t_content_stop, t_box, jitter);
        // From the last whole segment's end, or from the first sample when there is none.
        float t_first = t_box + (first + jitter) * step_mm;
        float march_from = march_last >= first ? t_box + (march_last + jitter) * step_mm + step_mm : t_first;
        float content_from = content_last >= first ? t_box + (content_last + jitter) * step_mm + step_mm : t_first;
        if (march_from == content_from)
            composite_ends(acc, acc_cue, o, d, march_from, t_march_end, t_content_end);
        else {
            vec4 closed = vec4(1.0);
            composite_ends(closed, acc_cue, o, d, march_from, t_march_end, t_march_end);
            composite_ends(acc, closed, o, d, content_from, t_content_end, t_content_end);
        }
    }
    write_cue(acc_cue);
    vec2 probe_seen = vec2(0.0);
    if (probe >= 0) {
        probe_seen = vec2(float(probe + 1), 1.0 - acc.a);
        acc = vec4(acc.rgb + (1.0 - acc.a) * probe_colours[probe], 1.0);
    }
    out_colour = acc;
    out_probe = probe_seen;
    write_counts();
}
