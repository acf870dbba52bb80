#version 330
// The stereo composer: study/presentation/compose.py's compose() per fragment, in the same integer steps.
uniform sampler2D left_image;   // RGB8, row 0 = top of the image (uploaded as is)
uniform sampler2D right_image;
uniform sampler2D overlay;      // RGBA8, one view (virtual screen) in size, row 0 = top
uniform int mode;               // study.presentation.compose.MODE_CODES
uniform int first_eye;          // rows/columns: eye of framebuffer line 0 (0 left, 1 right)
uniform int shown_eye;          // mono (and each quad buffer): the eye shown
uniform ivec2 framebuffer;      // (columns, rows)
uniform ivec2 image_offset;     // (column, row) of the image's top-left in view coordinates
uniform bool has_image;
uniform bool has_overlay;
uniform float red_gain;
uniform float cyan_gain;
out vec4 colour;

const int ROWS = 1, COLUMNS = 2, SIDE_BY_SIDE = 3, SIDE_BY_SIDE_HALF = 4, TOP_BOTTOM = 5, TOP_BOTTOM_HALF = 6, ANAGLYPH = 7;

vec4 fetch(sampler2D image, ivec2 at) {
    ivec2 size = textureSize(image, 0);
    if (any(lessThan(at, ivec2(0))) || any(greaterThanEqual(at, size))) return vec4(0.0);
    return texelFetch(image, at, 0);
}

void main() {
    int x = int(gl_FragCoord.x);
    int y = framebuffer.y - 1 - int(gl_FragCoord.y);  // row from the top
    int eye = shown_eye;
    ivec2 view = ivec2(x, y);
    if (mode == ROWS) {
        eye = (y % 2) ^ first_eye;
    } else if (mode == COLUMNS) {
        eye = (x % 2) ^ first_eye;
    } else if (mode == SIDE_BY_SIDE || mode == SIDE_BY_SIDE_HALF) {
        int half_width = framebuffer.x / 2;
        eye = x >= half_width ? 1 : 0;
        view.x = x - eye * half_width;
        if (mode == SIDE_BY_SIDE_HALF) view.x *= 2;
    } else if (mode == TOP_BOTTOM || mode == TOP_BOTTOM_HALF) {
        int half_height = framebuffer.y / 2;
        eye = y >= half_height ? 1 : 0;
        view.y = y - eye * half_height;
        if (mode == TOP_BOTTOM_HALF) view.y *= 2;
    }
    vec3 result = vec3(0.0);
    if (has_image) {
        ivec2 at = view - image_offset;
        vec3 left = fetch(left_image, at).rgb;
        vec3 right = fetch(right_image, at).rgb;
        if (mode == ANAGLYPH) result = vec3(red_gain * left.r, cyan_gain * right.gb);
        else result = eye == 0 ? left : right;
    }
    if (has_overlay) {
        vec4 text = fetch(overlay, view);
        result = result * (1.0 - text.a) + text.rgb * text.a;
    }
    colour = vec4(result, 1.0);
}
