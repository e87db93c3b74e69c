// A textured quad layer: four corners in the layer's own x-y plane,
// projected by clip_from_layer, sampled bilinearly. The texture is sRGB, so
// sampling yields linear colour; the sRGB target encodes it back.

struct Quad {
    clip_from_layer: mat4x4<f32>,
    half_size_m: vec2<f32>,
    opacity: f32,
    _pad: f32,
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

@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    let c = textureSample(layer_texture, layer_sampler, in.uv);
    return vec4<f32>(c.rgb, c.a * quad.opacity);
}
