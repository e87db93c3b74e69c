//! The heads-up display, shared by the preview and the headset's
//! projection layer: per eye a layer over the camera quad with the
//! dead-zone and release circles and the hit point ([`pixels::QuadOverlay`]),
//! posed like the controller's quad (newest encoders, where the hit is
//! computed, docs/design.md §5), and a text panel below the quads seen by both eyes.
//!
//! [`HudLayers`] owns the textures and turns what the controller did into
//! compositor layers; the pixels are drawn by [`pixels`].

pub mod pixels;

use glam::{DAffine3, DQuat, DVec2, DVec3};

use crate::compositor::{Compositor, CompositorError, EyeVisibility, QuadLayer, Space, TextureId};
use gazexr_core::{DeadZoneParams, Eye, JointAngles, Stereo, StereoRig, TickOutput};

use pixels::{EyeHudState, QuadOverlay, TextPanel};

/// Width of each eye's overlay texture.
const OVERLAY_WIDTH_PX: u32 = 384;
/// How often the text panel is redrawn.
const TEXT_PERIOD_S: f64 = 0.1;
/// The text panel's width in the headset frame.
const TEXT_WIDTH_M: f64 = 0.9;

/// What the HUD shows of one control tick.
#[derive(Debug, Clone, Copy)]
pub struct HudInput<'a> {
    /// The newest encoder reading: where the controller's quads are.
    pub measured: JointAngles,
    pub out: Option<&'a TickOutput>,
    /// Per eye, the dead zone's release time left while it arms.
    pub release_remaining_s: Stereo<Option<f64>>,
    /// The controller's quads on the neck, seen from the head (`hRb·bRn`;
    /// the identity for head-locked quads), and for world-locked layers the
    /// head in the local frame (DESIGN §8).
    pub head_from_neck: DQuat,
    pub local_from_head: DQuat,
}

impl HudInput<'_> {
    /// Each eye's state as the HUD labels it.
    pub fn states(&self) -> Stereo<EyeHudState> {
        Stereo::from_fn(|eye| match self.out {
            Some(out) => EyeHudState::new(
                out.deadzone[eye],
                self.release_remaining_s[eye],
                out.hit_m[eye].is_some(),
            ),
            None => EyeHudState::NoHit,
        })
    }
}

fn overlays_for(rig: &StereoRig, deadzone: &DeadZoneParams) -> Stereo<QuadOverlay> {
    Stereo::from_fn(|eye| {
        QuadOverlay::new(
            // The camera the quad shows (a mono robot's one camera).
            rig.cameras[rig.shows(eye)],
            rig.depth_m,
            OVERLAY_WIDTH_PX,
            deadzone.radius_m,
            deadzone.radius_m + deadzone.release_offset_m,
        )
    })
}

/// The HUD's textures on one compositor.
pub struct HudLayers {
    rig: StereoRig,
    overlays: Stereo<QuadOverlay>,
    overlay_textures: Stereo<TextureId>,
    text: TextPanel,
    text_texture: TextureId,
    text_drawn_s: f64,
}

impl HudLayers {
    pub fn new(
        compositor: &mut Compositor,
        rig: StereoRig,
        deadzone: &DeadZoneParams,
    ) -> Result<Self, CompositorError> {
        let overlays = overlays_for(&rig, deadzone);
        let (lw, lh) = overlays.left.size_px();
        let (rw, rh) = overlays.right.size_px();
        let overlay_textures = Stereo::new(
            compositor.create_texture(lw, lh, "hud-left")?,
            compositor.create_texture(rw, rh, "hud-right")?,
        );
        let text = TextPanel::new(1280, 640);
        let (tw, th) = text.size_px();
        let text_texture = compositor.create_texture(tw, th, "hud-text")?;
        Ok(Self {
            rig,
            overlays,
            overlay_textures,
            text,
            text_texture,
            text_drawn_s: f64::NEG_INFINITY,
        })
    }

    /// A new rig and dead zone (tuned while running): the circles are
    /// drawn anew on the same textures (their size follows the cameras).
    pub fn retune(&mut self, rig: StereoRig, deadzone: &DeadZoneParams) {
        self.overlays = overlays_for(&rig, deadzone);
        self.rig = rig;
    }

    /// Draws the HUD for `input` and appends its layers to `layers`. The
    /// text panel is redrawn every [`TEXT_PERIOD_S`] with `lines` (called
    /// with the eyes' states only then).
    pub fn push_layers(
        &mut self,
        compositor: &Compositor,
        space: Space,
        input: &HudInput<'_>,
        now_s: f64,
        lines: impl FnOnce(&Stereo<EyeHudState>) -> Vec<(String, [u8; 3])>,
        layers: &mut Vec<QuadLayer>,
    ) -> Result<(), CompositorError> {
        let states = input.states();
        let measured = input.measured.to_eye_angles();
        let into_space = match space {
            Space::View => DAffine3::IDENTITY,
            Space::Local => DAffine3::from_quat(input.local_from_head),
        };
        for eye in Eye::BOTH {
            let hit = input.out.and_then(|o| o.hit_m[eye]);
            let img = self.overlays[eye].draw(hit, states[eye]);
            compositor.update_texture(self.overlay_textures[eye], img.as_raw())?;
            layers.push(QuadLayer {
                name: format!("hud-{}", eye.name()),
                space,
                headset_from_layer: into_space
                    * self
                        .rig
                        .headset_from_quad_on(eye, input.head_from_neck, &measured),
                size_m: self.rig.quad_size_m(eye),
                eye_visibility: EyeVisibility::only(eye),
                texture: self.overlay_textures[eye],
            });
        }
        if now_s - self.text_drawn_s >= TEXT_PERIOD_S {
            self.text_drawn_s = now_s;
            let img = self.text.draw(&lines(&states));
            compositor.update_texture(self.text_texture, img.as_raw())?;
        }
        let quad_half_h = self.rig.quad_size_m(Eye::Left).y / 2.0;
        let (tw, th) = self.text.size_px();
        let height_m = TEXT_WIDTH_M * th as f64 / tw as f64;
        layers.push(QuadLayer {
            name: "hud-text".into(),
            space: Space::View,
            headset_from_layer: DAffine3::from_translation(DVec3::new(
                0.0,
                -quad_half_h - 0.03 - height_m / 2.0,
                self.rig.depth_m,
            )),
            size_m: DVec2::new(TEXT_WIDTH_M, height_m),
            eye_visibility: EyeVisibility::Both,
            texture: self.text_texture,
        });
        Ok(())
    }
}

/// The HUD text's lines that every viewer shows: each eye's state and hit
/// distance, joints and command.
pub fn common_lines(states: &Stereo<EyeHudState>, input: &HudInput<'_>) -> Vec<(String, [u8; 3])> {
    let white = [235, 235, 235];
    let hit = |eye: Eye| {
        input
            .out
            .and_then(|o| o.hit_m[eye])
            .map_or_else(|| "  -  ".to_owned(), |h| format!("{:5.3}", h.length()))
    };
    let q = input.measured;
    let v = input.out.map(|o| o.command).unwrap_or_default();
    let eye_line = |eye: Eye| {
        (
            format!(
                "{:<5} {:<14} hit {} m",
                eye.name(),
                states[eye].label(),
                hit(eye)
            ),
            white,
        )
    };
    vec![
        eye_line(Eye::Left),
        eye_line(Eye::Right),
        (
            format!(
                "joints  t {:+6.2} vs {:+6.2} vg {:+6.2} deg",
                q.tilt_deg, q.version_deg, q.vergence_deg
            ),
            white,
        ),
        (
            format!(
                "command t {:+6.2} vs {:+6.2} vg {:+6.2} deg/s",
                v.tilt_deg_s, v.version_deg_s, v.vergence_deg_s
            ),
            white,
        ),
    ]
}
