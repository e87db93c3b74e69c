//! Labels and image overlays that other modules write to YARP ports (the
//! carried weight, a map), drawn head-locked over the cameras by the
//! preview and the headset (`overlays` in the config).
//!
//! [`OverlayFeed`] holds the newest message of each, shared with the
//! ports' threads ([`ports`]); [`Overlays`] is a viewer's view of it: each
//! frame it says which overlays show (switched on over RPC, a message
//! received, not older than the timeout) and keeps each one's image,
//! drawn anew only when a new message came.

pub mod ports;

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use glam::{DAffine3, DVec2, DVec3};
use image::RgbaImage;

use crate::config::{Config, LabelConfig, OverlaysConfig};
use gazexr_render::hud::pixels::label_image;

/// The newest message of one overlay, drawn.
#[derive(Debug, Clone)]
struct Newest {
    image: Arc<RgbaImage>,
    at: Instant,
    /// Counts messages across the feed: a drawer uploads an image when it moved.
    seq: u64,
}

/// The newest image of each overlay (labels first, then image overlays,
/// in config order), drawn by the ports' threads.
#[derive(Debug, Default)]
pub struct OverlayFeed {
    newest: Vec<Option<Newest>>,
    seq: u64,
}

pub type SharedFeed = Arc<Mutex<OverlayFeed>>;

/// Locks `feed` even if a port's thread panicked while holding it.
pub fn lock(feed: &Mutex<OverlayFeed>) -> MutexGuard<'_, OverlayFeed> {
    feed.lock().unwrap_or_else(|p| p.into_inner())
}

impl OverlayFeed {
    pub fn new(config: &OverlaysConfig) -> Self {
        Self {
            newest: vec![None; config.labels.len() + config.images.len()],
            seq: 0,
        }
    }

    pub(crate) fn shared(self) -> SharedFeed {
        Arc::new(Mutex::new(self))
    }

    /// Overlay `index` now shows `image` (received `at`); an index out of
    /// range is ignored.
    pub fn set(&mut self, index: usize, image: RgbaImage, at: Instant) {
        self.seq += 1;
        if let Some(slot) = self.newest.get_mut(index) {
            *slot = Some(Newest {
                image: Arc::new(image),
                at,
                seq: self.seq,
            });
        }
    }
}

/// A label's text drawn as its config says, the size of its texture.
pub(crate) fn draw_label(label: &LabelConfig, text: &str) -> RgbaImage {
    label_image(
        text,
        label.texture_px(),
        label.text_rgb,
        label.background_rgba,
    )
}

/// One overlay shown this frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shown {
    /// Into [`Overlays::image`] and friends: labels first, then images.
    pub(crate) index: usize,
    /// The message its image shows: a drawer uploads it when this moved
    /// past the one it uploaded last.
    pub(crate) seq: u64,
}

/// Where one overlay goes and what it shows now.
#[derive(Debug, Clone)]
struct Placed {
    name: String,
    /// Into the lab's switches: labels', or image overlays'.
    is_label: bool,
    config_index: usize,
    timeout: Option<Duration>,
    headset_from_layer: DAffine3,
    size_m: DVec2,
    texture_px: (u32, u32),
    image: Arc<RgbaImage>,
}

/// A viewer's overlays: which show, and their images.
#[derive(Debug, Clone)]
pub struct Overlays {
    feed: SharedFeed,
    placed: Vec<Placed>,
}

impl Overlays {
    pub(crate) fn new(config: &Config, feed: SharedFeed) -> Self {
        let o = &config.overlays;
        let place =
            |name: String, is_label, config_index, timeout_s: Option<f64>, at, size, px| Placed {
                name,
                is_label,
                config_index,
                timeout: timeout_s.map(Duration::from_secs_f64),
                headset_from_layer: DAffine3::from_translation(DVec3::from_array(at)),
                size_m: DVec2::from_array(size),
                texture_px: px,
                image: Arc::new(RgbaImage::new(1, 1)),
            };
        let labels = o.labels.iter().enumerate().map(|(i, l)| {
            let px = l.texture_px();
            place(
                format!("label-{i}"),
                true,
                i,
                l.timeout_s,
                l.position_m,
                l.size_m,
                px,
            )
        });
        let images = o.images.iter().enumerate().map(|(i, g)| {
            let px = (g.width_px, g.height_px);
            place(
                format!("image-{i}"),
                false,
                i,
                g.timeout_s,
                g.position_m,
                g.size_m,
                px,
            )
        });
        Self {
            feed,
            placed: labels.chain(images).collect(),
        }
    }

    /// Labels and image overlays together.
    pub(crate) fn len(&self) -> usize {
        self.placed.len()
    }

    pub fn is_empty(&self) -> bool {
        self.placed.is_empty()
    }

    /// Overlay `index`'s texture size (the same for every message).
    pub(crate) fn texture_px(&self, index: usize) -> (u32, u32) {
        self.placed[index].texture_px
    }

    /// Its pose in the headset frame (head-locked) and size.
    pub(crate) fn placement(&self, index: usize) -> (DAffine3, DVec2) {
        let p = &self.placed[index];
        (p.headset_from_layer, p.size_m)
    }

    /// Its image, `texture_px` large, from the newest message shown.
    pub(crate) fn image(&self, index: usize) -> &RgbaImage {
        &self.placed[index].image
    }

    /// A name for logs and layer records: `label-0`, `image-1`.
    pub(crate) fn name(&self, index: usize) -> &str {
        &self.placed[index].name
    }

    /// The overlays that show at `now`: switched on (`labels_enabled`,
    /// `images_enabled`: the lab's, by config index), with a message no
    /// older than the timeout. Only images are handed over, never drawn here.
    pub(crate) fn update(
        &mut self,
        now: Instant,
        labels_enabled: &[bool],
        images_enabled: &[bool],
    ) -> Vec<Shown> {
        let feed = lock(&self.feed);
        let mut shown = Vec::new();
        for (index, p) in self.placed.iter_mut().enumerate() {
            let switches = if p.is_label {
                labels_enabled
            } else {
                images_enabled
            };
            let Some(newest) = feed.newest.get(index).and_then(Option::as_ref) else {
                continue;
            };
            let fresh = p
                .timeout
                .is_none_or(|t| now.saturating_duration_since(newest.at) <= t);
            if switches.get(p.config_index) != Some(&true) || !fresh {
                continue;
            }
            p.image = newest.image.clone();
            shown.push(Shown {
                index,
                seq: newest.seq,
            });
        }
        shown
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> Config {
        Config::from_json_str(
            r#"{"overlays": {
                "labels": [{"port": "/t/weight:i", "timeout_s": 0.5, "text_rgb": [255, 255, 0]},
                           {"port": "/t/note:i", "timeout_s": null, "enabled": false}],
                "images": [{"port": "/t/map:i", "width_px": 4, "height_px": 2}]
            }}"#,
        )
        .unwrap()
    }

    fn indices(shown: &[Shown]) -> Vec<usize> {
        shown.iter().map(|s| s.index).collect()
    }

    #[test]
    fn a_label_shows_while_fresh_and_switched_on() {
        let config = config();
        let feed = OverlayFeed::new(&config.overlays).shared();
        let mut overlays = Overlays::new(&config, feed.clone());
        assert_eq!(overlays.len(), 3);
        assert_eq!(overlays.name(2), "image-0");
        let t0 = Instant::now();
        let on = [true, true];
        // Nothing received: nothing shows.
        assert!(overlays.update(t0, &on, &[true]).is_empty());
        let label = |i: usize, text: &str| draw_label(&config.overlays.labels[i], text);
        lock(&feed).set(0, label(0, "12.5 kg"), t0);
        lock(&feed).set(1, label(1, "note"), t0);
        let shown = overlays.update(t0 + Duration::from_millis(100), &on, &[true]);
        assert_eq!(indices(&shown), [0, 1]);
        assert_eq!(overlays.image(0).dimensions(), overlays.texture_px(0));
        assert_eq!(overlays.image(0), &label(0, "12.5 kg"));
        // The same message again: the same image, not a copy.
        let before = Arc::clone(&overlays.placed[0].image);
        let again = overlays.update(t0 + Duration::from_millis(200), &on, &[true]);
        assert_eq!(again, shown);
        assert!(Arc::ptr_eq(&before, &overlays.placed[0].image));
        // Past its 0.5 s timeout the first goes; the second has none.
        let late = overlays.update(t0 + Duration::from_millis(600), &on, &[true]);
        assert_eq!(indices(&late), [1]);
        // Switched off over RPC: gone, whatever arrives.
        lock(&feed).set(0, label(0, "13 kg"), t0 + Duration::from_millis(700));
        let off = overlays.update(t0 + Duration::from_millis(800), &[false, true], &[true]);
        assert_eq!(indices(&off), [1]);
        // The config's `enabled` is what the lab starts with.
        let lab = crate::lab::Lab::new(&config, None);
        assert_eq!(lab.labels_enabled, [true, false]);
        assert_eq!(lab.guis_enabled, [true]);
    }

    #[test]
    fn an_image_overlay_shows_the_image_received() {
        let config = config();
        let feed = OverlayFeed::new(&config.overlays).shared();
        let mut overlays = Overlays::new(&config, feed.clone());
        let t0 = Instant::now();
        let img = RgbaImage::from_pixel(4, 2, image::Rgba([1, 2, 3, 255]));
        lock(&feed).set(2, img.clone(), t0);
        let shown = overlays.update(t0, &[false, false], &[true]);
        assert_eq!(indices(&shown), [2]);
        assert_eq!(overlays.image(2), &img);
        // Its 2 s default timeout.
        assert!(overlays
            .update(t0 + Duration::from_millis(2100), &[false, false], &[true])
            .is_empty());
    }
}
