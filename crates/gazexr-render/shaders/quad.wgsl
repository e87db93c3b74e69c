// A textured quad layer: four corners in the layer's own x-y plane,
// projected by clip_from_layer, sampled bilinearly. The texture is sRGB, so
// sampling yields linear colour; the sRGB target encodes it back. A
// foveated video frame's texture is undone here: the quad's texture
// coordinate (the camera image's) maps through the frame's warp onto the
// smaller coded texture (gazexr_core::fovea::WarpShaderParams; the
// identity leaves every coordinate exactly as it is).

struct Quad {
    clip_from_layer: mat4x4<f32>,
    half_size_m: vec2<f32>,
    opacity: f32,
    _pad: f32,
    // Per axis: knots (a_u, b_u, a_v, b_v), slopes (before, fovea, after, 0).
    warp_x_knots: vec4<f32>,
    warp_x_slopes: vec4<f32>,
    warp_y_knots: vec4<f32>,
    warp_y_slopes: vec4<f32>,
    // The inset layout's crop (WarpShaderParams::inset): base extent and
    // last uv; source size and fovea centre (px); inner and outer radius
    // (px, negative: no crop); crop scale and offset; crop first, last uv.
    inset_base: vec4<f32>,
    inset_disc: vec4<f32>,
    inset_radii: vec4<f32>,
    inset_map: vec4<f32>,
    inset_bounds: vec4<f32>,
};

@group(0) @binding(0) var<uniform> quad: Quad;
@group(1) @binding(0) var layer_texture: texture_2d<f32>;
@group(1) @binding(1) var layer_sampler: sampler;

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) uv: vec2<f32>,
};

// Triangle strip: 0 top-left, 1 bottom-left, 2 top-right, 3 bottom-right.
// Texture (0, 0) is the top-left corner (-x, +y).
@vertex
fn vs_main(@builtin(vertex_index) index: u32) -> VertexOut {
    let uv = vec2<f32>(f32(index >> 1u), f32(index & 1u));
    let p = vec2<f32>((uv.x * 2.0 - 1.0) * quad.half_size_m.x, (1.0 - uv.y * 2.0) * quad.half_size_m.y);
    var out: VertexOut;
    out.clip = quad.clip_from_layer * vec4<f32>(p, 0.0, 1.0);
    out.uv = uv;
    return out;
}

// One axis of the warp, the same expressions as
// WarpShaderParams::coded_uv_from_source_uv: continuous and piecewise
// linear, v = u·before before a_u, a_v + (u − a_u)·fovea up to b_u, then
// b_v + (u − b_u)·after.
fn warp_axis(u: f32, knots: vec4<f32>, slopes: vec4<f32>) -> f32 {
    let before = u * slopes.x;
    let fovea = knots.z + (u - knots.x) * slopes.y;
    let after = knots.w + (u - knots.y) * slopes.z;
    return select(select(after, fovea, u < knots.y), before, u < knots.x);
}

// The same expressions as WarpShaderParams::coded_sample: the base's
// coordinate (the separable warp scaled into the base, kept off the
// crop's strip), the crop's (clamped into it) and the crop's weight, which
// fades from 1 at the inner radius to 0 at the outer. Both samples are
// always taken (textureSample wants uniform control flow); with no crop
// the weight is 0 and mix gives the base's sample exactly.
@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    let warped = vec2<f32>(
        warp_axis(in.uv.x, quad.warp_x_knots, quad.warp_x_slopes),
        warp_axis(in.uv.y, quad.warp_y_knots, quad.warp_y_slopes),
    );
    let base_uv = min(warped * quad.inset_base.xy, quad.inset_base.zw);
    let crop_uv = clamp(
        in.uv * quad.inset_map.xy + quad.inset_map.zw,
        quad.inset_bounds.xy,
        quad.inset_bounds.zw,
    );
    let d = in.uv * quad.inset_disc.xy - quad.inset_disc.zw;
    let r = sqrt(d.x * d.x + d.y * d.y);
    let w = clamp((quad.inset_radii.y - r) / (quad.inset_radii.y - quad.inset_radii.x), 0.0, 1.0);
    let base = textureSample(layer_texture, layer_sampler, base_uv);
    let crop = textureSample(layer_texture, layer_sampler, crop_uv);
    let c = mix(base, crop, w);
    return vec4<f32>(c.rgb, c.a * quad.opacity);
}
