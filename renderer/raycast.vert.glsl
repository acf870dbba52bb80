#version 430
// The proxy box (texture space [box_low, box_high], renderer.march.proxy_box) as 12 triangles,
// wound counter-clockwise seen from outside; the driver culls the front faces, so every pixel
// whose ray can meet a visible brick or a probe is shaded exactly once, even with the eye
// inside the box. The fragment shader builds each ray itself from gl_FragCoord.
uniform vec3 box_low;
uniform vec3 box_high;
uniform mat4 texture_to_clip;

const int CORNERS[36] = int[36](4, 6, 2, 4, 2, 0, 1, 3, 7, 1, 7, 5, 0, 1, 5, 0, 5, 4,
                                6, 7, 3, 6, 3, 2, 2, 3, 1, 2, 1, 0, 4, 5, 7, 4, 7, 6);

void main() {
    int corner = CORNERS[gl_VertexID];  // bit 0: x, bit 1: y, bit 2: z at the box's high side
    vec3 side = vec3(corner & 1, (corner >> 1) & 1, (corner >> 2) & 1);
    gl_Position = texture_to_clip * vec4(mix(box_low, box_high, side), 1.0);
}
