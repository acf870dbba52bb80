// Gradient-free shading: the light volume's occlusion (.r the content's, .g the cue's).

// Light factors at p: x for the content, y for the cue.
vec2 light_factors(vec3 p) {
    return ambient + diffuse * (1.0 - textureLod(light_occlusion, p + light_offset, 0.0).rg);
}
