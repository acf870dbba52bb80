#version 430
// Trilinear-sample throughput (benchmarks/dev/throughput.py): every fragment takes `sample_count`
// filtered fetches from an R32F 3D texture and accumulates them, so none can be dropped.
// The driver prepends "#define RANDOM" (scattered positions instead of a ray march) and/or
// "#define CLASSIFIED" (each value then looked up in a 4096 x 1 RGBA32F table at the nearest
// entry and composited front to back, as raycast.frag.glsl does post-classified) after the
// version line.
// Fetches use textureLod (level 0), as the ray caster does.

uniform sampler3D volume_values;   // R32F, linear, clamped to edge
uniform sampler2D classification;  // 4096 x 1 RGBA32F, nearest
uniform vec2 image_size_px;
uniform int sample_count;
uniform float step;                // texture units between a ray's samples
uniform int march_axis;            // the texture axis the coherent rays march along: 0 x, 1 y, 2 z

out vec4 out_colour;

uint pcg_hash(uint v) {
    uint state = v * 747796405u + 2891336453u;
    uint word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

void main() {
    vec2 pixel = gl_FragCoord.xy / image_size_px;
    // A pinhole ray entering the face where the march axis is 0 at this pixel's place, fanning
    // out a little: neighbouring fragments fetch neighbouring texels, each sample moves `step`
    // deeper. In (across, across, along) order, then the march axis takes `along`: a 3D
    // texture is stored x fastest, so the axis decides how far apart in memory the samples are.
    vec3 origin = vec3(0.05 + 0.9 * pixel, 0.0);
    vec3 dir = normalize(vec3(0.2 * (pixel - 0.5), 1.0));
    if (march_axis == 0) { origin = origin.zxy; dir = dir.zxy; }
    else if (march_axis == 1) { origin = origin.xzy; dir = dir.xzy; }
#ifdef RANDOM
    uint seed = pcg_hash(uint(gl_FragCoord.x) ^ pcg_hash(uint(gl_FragCoord.y)));
#endif
    vec4 acc = vec4(0.0);
    for (int k = 0; k < sample_count; ++k) {
#ifdef RANDOM
        seed = pcg_hash(seed);
        vec3 p = vec3(uvec3(seed, seed >> 10u, seed >> 20u) & 1023u) / 1024.0;
#else
        vec3 p = origin + (float(k) + 0.5) * step * dir;
#endif
        float value = textureLod(volume_values, p, 0.0).r;
#ifdef CLASSIFIED
        vec4 entry = textureLod(classification, vec2(value, 0.5), 0.0);
        acc += (1.0 - acc.a) * vec4(entry.rgb * entry.a, entry.a);
#else
        acc += vec4(value);
#endif
    }
    out_colour = acc;
}
