// A simulated robot camera: for each camera pixel, the pinhole ray
// (x right, y up, looking -z) rotated into the robot head frame, looked up
// in an equirectangular panorama of the world at infinity.
// Panorama: u = 0.5 - lon / 2pi, v = 0.5 - lat / pi, lon = atan2(-x, -z)
// (+ left), lat = asin(y) (+ up).
// The robot's eyelid, in front of the camera, covers the image from the top
// and the bottom edges alike: closed c hides the top and bottom c/2 of the
// rows (c = 1: the whole image).

struct Camera {
    // Columns of robot_from_camera (w unused).
    robot_from_camera: mat4x4<f32>,
    // fx, fy, cx, cy in pixels.
    intrinsics_px: vec4<f32>,
    // The eyelid's closedness in [0, 1], the image height in pixels.
    eyelid: vec4<f32>,
    // The eyelid's colour, linear RGB.
    eyelid_rgb: vec4<f32>,
};

@group(0) @binding(0) var<uniform> camera: Camera;
@group(0) @binding(1) var panorama: texture_2d<f32>;
@group(0) @binding(2) var panorama_sampler: sampler;

const PI: f32 = 3.14159265358979;

@vertex
fn vs_main(@builtin(vertex_index) index: u32) -> @builtin(position) vec4<f32> {
    let uv = vec2<f32>(f32((index << 1u) & 2u), f32(index & 2u));
    return vec4<f32>(uv.x * 2.0 - 1.0, 1.0 - uv.y * 2.0, 0.0, 1.0);
}

@fragment
fn fs_main(@builtin(position) pixel: vec4<f32>) -> @location(0) vec4<f32> {
    let k = camera.intrinsics_px;
    let lid_px = 0.5 * camera.eyelid.x * camera.eyelid.y;
    if (pixel.y < lid_px || pixel.y > camera.eyelid.y - lid_px) {
        return vec4<f32>(camera.eyelid_rgb.rgb, 1.0);
    }
    let in_camera = vec3<f32>((pixel.x - k.z) / k.x, (k.w - pixel.y) / k.y, -1.0);
    let d = normalize((camera.robot_from_camera * vec4<f32>(in_camera, 0.0)).xyz);
    let lon = atan2(-d.x, -d.z);
    let lat = asin(clamp(d.y, -1.0, 1.0));
    let uv = vec2<f32>(0.5 - lon / (2.0 * PI), 0.5 - lat / PI);
    return textureSampleLevel(panorama, panorama_sampler, uv, 0.0);
}
