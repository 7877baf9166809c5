//! What the sensor faults do to one tick's readings.

/// What the fault model does to one reading. 24 bytes: every sensor node
/// resets and reads three of them a tick. All zeros is none (`Default`).
#[derive(Clone, Copy, Debug, PartialEq, Default, bytemuck::Zeroable)]
pub struct FaultEffect {
    /// Additive fault δ [m].
    pub delta: f64,
    /// The value in place of the reading, when `holds` is not [`HOLD_NONE`].
    value: f64,
    holds: u8,
    /// No new reading (`dropout`, `intermittent`; for vision, tracking lost).
    pub dropout: bool,
}

const HOLD_NONE: u8 = 0;
/// `value` is a `stuck_at` value.
const HOLD_STUCK: u8 = 1;
/// `value` replaces the reading, and may be non-finite (`garbage`,
/// `spikes`); it wins over a stuck value.
const HOLD_REPLACE: u8 = 2;

impl FaultEffect {
    pub fn active(&self) -> bool {
        // `|`, not `||`: three compares, no branch
        (self.delta != 0.0) | (self.holds != HOLD_NONE) | self.dropout
    }

    /// The value a `stuck_at` fault holds the reading at, unless a
    /// replacing fault acts too.
    pub fn stuck(&self) -> Option<f64> {
        (self.holds == HOLD_STUCK).then_some(self.value)
    }

    /// The value that replaces the reading (`garbage`, `spikes`).
    pub fn replace(&self) -> Option<f64> {
        (self.holds == HOLD_REPLACE).then_some(self.value)
    }

    /// The value the reading is, whatever its δ: replaced, else stuck.
    pub fn held(&self) -> Option<f64> {
        (self.holds != HOLD_NONE).then_some(self.value)
    }

    pub(crate) fn set_stuck(&mut self, v: f64) {
        if self.holds != HOLD_REPLACE {
            (self.value, self.holds) = (v, HOLD_STUCK);
        }
    }

    pub(crate) fn set_replace(&mut self, v: f64) {
        (self.value, self.holds) = (v, HOLD_REPLACE);
    }
}

/// The effects of one tick, by target.
#[derive(Clone, Copy, Debug, PartialEq, Default, bytemuck::Zeroable)]
pub struct FaultEffects {
    pub altimeter: FaultEffect,
    pub imu: FaultEffect,
    pub vision: FaultEffect,
}
