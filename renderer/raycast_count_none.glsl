// Nothing counted (every image but the benchmarks' and the tests' counts).

void count_brick_test() {}
void count_sample(vec2 lit, float front, float back) {}
void write_counts() {}
