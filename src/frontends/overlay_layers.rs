//! The overlays ([`crate::overlays`]) as compositor layers: one texture
//! each, uploaded when a new message came, drawn head-locked and seen by
//! both eyes, over the cameras and the HUD. The preview and the headset's
//! projection layer draw them so; the headset's quad layers submit them
//! to the runtime as quads of their own (`frontends::headset`).

use std::time::Instant;

use gazexr_render::compositor::{
    Compositor, CompositorError, EyeVisibility, QuadLayer, Space, TextureId,
};

use crate::overlays::{Overlays, Shown};

/// Each overlay's texture on one compositor, and the message it holds.
pub(crate) struct OverlayLayers {
    textures: Vec<TextureId>,
    uploaded: Vec<u64>,
}

impl OverlayLayers {
    pub(crate) fn new(
        compositor: &mut Compositor,
        overlays: &Overlays,
    ) -> Result<Self, CompositorError> {
        let textures = (0..overlays.len())
            .map(|i| {
                let (w, h) = overlays.texture_px(i);
                compositor.create_texture(w, h, overlays.name(i))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            uploaded: vec![0; textures.len()],
            textures,
        })
    }

    /// Appends a layer for each overlay in `shown` (from
    /// [`Overlays::update`]), uploading the images that changed.
    pub(crate) fn push_layers(
        &mut self,
        compositor: &Compositor,
        overlays: &Overlays,
        shown: &[Shown],
        layers: &mut Vec<QuadLayer>,
    ) -> Result<(), CompositorError> {
        for s in shown {
            let texture = self.textures[s.index];
            if self.uploaded[s.index] != s.seq {
                compositor.update_texture(texture, overlays.image(s.index).as_raw())?;
                self.uploaded[s.index] = s.seq;
            }
            let (headset_from_layer, size_m) = overlays.placement(s.index);
            layers.push(QuadLayer {
                name: overlays.name(s.index).to_owned(),
                space: Space::View,
                headset_from_layer,
                size_m,
                eye_visibility: EyeVisibility::Both,
                texture,
            });
        }
        Ok(())
    }
}

/// The overlays that show now, with the lab's switches.
pub(crate) fn shown_now(overlays: &mut Overlays, lab: &crate::lab::LiveView) -> Vec<Shown> {
    overlays.update(Instant::now(), &lab.labels_enabled, &lab.guis_enabled)
}
