// The counting variant (benchmarks, tests): its own image, out_sample_counts, holds per ray the
// samples taken, those with non-zero opacity, and the sample passes and brick-test passes the
// fragment's SIMD group ran (lane_share). raycast.py (fragment_source) moves the #extension
// lines to the top of the program.
#extension GL_ARB_shader_ballot : enable
#extension GL_ARB_gpu_shader_int64 : enable

layout(location = 3) out vec4 out_sample_counts;  // taken, with opacity > 0, sample passes, brick-test passes

vec4 counted = vec4(0.0);

// This fragment's share of one pass of the loop it is in: a SIMD group (llvmpipe: 8 fragments,
// two 2x2 quads) runs each pass for all its lanes while any is active, so the shares summed
// over an image are the lane-passes the groups ran, the idle lanes' included. A pass that no
// lane of the group is in (llvmpipe runs a loop's first pass regardless) adds nothing: the
// sums are a lower bound. Without ballot the shares are 0: not measured.
float lane_share() {
#if defined(GL_ARB_shader_ballot) && defined(GL_ARB_gpu_shader_int64)
    uvec2 lanes = unpackUint2x32(ballotARB(true));
    return float(gl_SubGroupSizeARB) / float(bitCount(lanes.x) + bitCount(lanes.y));
#else
    return 0.0;
#endif
}

void count_brick_test() { counted.w += lane_share(); }

void count_sample(vec2 lit, float front, float back) {
    counted.xyz += vec3(1.0, classify(classification, lit.x, front, back).a > 0.0 ? 1.0 : 0.0, lane_share());
}

void write_counts() { out_sample_counts = counted; }
