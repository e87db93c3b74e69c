//! Per-eye pairs: the left and right of everything stereo.

use serde::{Deserialize, Serialize};

/// One of the operator's (and the robot's) two eyes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Eye {
    Left,
    Right,
}

impl Eye {
    pub const BOTH: [Eye; 2] = [Eye::Left, Eye::Right];

    /// −1 for the left eye, +1 for the right: the sign of its x offset in the headset frame.
    pub fn side_sign(self) -> f64 {
        match self {
            Eye::Left => -1.0,
            Eye::Right => 1.0,
        }
    }

    pub fn other(self) -> Eye {
        match self {
            Eye::Left => Eye::Right,
            Eye::Right => Eye::Left,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Eye::Left => "left",
            Eye::Right => "right",
        }
    }
}

/// A value for each eye; serialises as `{"left": .., "right": ..}`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stereo<T> {
    pub left: T,
    pub right: T,
}

impl<T> Stereo<T> {
    pub fn new(left: T, right: T) -> Self {
        Self { left, right }
    }

    /// Builds both sides from one function of the eye.
    pub fn from_fn(mut f: impl FnMut(Eye) -> T) -> Self {
        Self {
            left: f(Eye::Left),
            right: f(Eye::Right),
        }
    }

    pub fn get(&self, eye: Eye) -> &T {
        match eye {
            Eye::Left => &self.left,
            Eye::Right => &self.right,
        }
    }

    pub fn get_mut(&mut self, eye: Eye) -> &mut T {
        match eye {
            Eye::Left => &mut self.left,
            Eye::Right => &mut self.right,
        }
    }

    pub fn map<U>(&self, mut f: impl FnMut(Eye, &T) -> U) -> Stereo<U> {
        Stereo {
            left: f(Eye::Left, &self.left),
            right: f(Eye::Right, &self.right),
        }
    }
}

impl<T> std::ops::Index<Eye> for Stereo<T> {
    type Output = T;
    fn index(&self, eye: Eye) -> &T {
        self.get(eye)
    }
}

impl<T> std::ops::IndexMut<Eye> for Stereo<T> {
    fn index_mut(&mut self, eye: Eye) -> &mut T {
        self.get_mut(eye)
    }
}
