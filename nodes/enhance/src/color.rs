//! Color-space helpers: sRGB ↔ linear RGB by look-up tables, CIELAB lightness L* of the
//! luminance Y (D65, Rec. 709 primaries).

/// Entries of the linear → sRGB table (linear values are quantized to this many steps).
const LINEAR_STEPS: usize = 16384;
/// Entries of the Y → L* table.
const Y_STEPS: usize = 16384;

/// Precomputed tables (built once, ~200 KiB).
#[derive(Debug, Clone)]
pub struct ColorTables {
    to_linear: [f32; 256],
    to_srgb: Vec<u8>,
    lightness: Vec<f32>,
}

/// sRGB transfer function, [0, 1] → [0, 1] linear.
pub fn srgb_to_linear(v: f32) -> f32 {
    if v <= 0.04045 { v / 12.92 } else { ((v + 0.055) / 1.055).powf(2.4) }
}

/// Inverse sRGB transfer function.
pub fn linear_to_srgb(v: f32) -> f32 {
    if v <= 0.003_130_8 { v * 12.92 } else { 1.055 * v.powf(1.0 / 2.4) - 0.055 }
}

/// CIELAB L* in [0, 100] of a relative luminance Y in [0, 1].
pub fn lightness_of(y: f32) -> f32 {
    let e = (6.0f32 / 29.0).powi(3);
    let f = if y > e { y.cbrt() } else { y / (3.0 * (6.0f32 / 29.0).powi(2)) + 4.0 / 29.0 };
    116.0 * f - 16.0
}

/// Relative luminance Y of a lightness L* (inverse of [`lightness_of`]).
pub fn luminance_of(l: f32) -> f32 {
    let t = (l + 16.0) / 116.0;
    let d = 6.0f32 / 29.0;
    if t > d { t * t * t } else { 3.0 * d * d * (t - 4.0 / 29.0) }
}

impl Default for ColorTables {
    fn default() -> Self {
        Self::new()
    }
}

impl ColorTables {
    /// Builds the tables.
    pub fn new() -> Self {
        let to_linear = std::array::from_fn(|i| srgb_to_linear(i as f32 / 255.0));
        let to_srgb = (0..LINEAR_STEPS)
            .map(|i| (linear_to_srgb(i as f32 / (LINEAR_STEPS - 1) as f32) * 255.0).round().clamp(0.0, 255.0) as u8)
            .collect();
        let lightness = (0..Y_STEPS).map(|i| lightness_of(i as f32 / (Y_STEPS - 1) as f32)).collect();
        ColorTables { to_linear, to_srgb, lightness }
    }

    /// Linear value of an 8-bit sRGB value.
    #[inline]
    pub fn linear(&self, v: u8) -> f32 {
        self.to_linear[v as usize]
    }

    /// 8-bit sRGB of a linear value (clamped to [0, 1]).
    #[inline]
    pub fn srgb(&self, v: f32) -> u8 {
        // max/min instead of clamp: no NaN/ordering checks in the hot loop (NaN maps to 0)
        let i = (v * (LINEAR_STEPS - 1) as f32 + 0.5) as i32;
        self.to_srgb[i.max(0).min(LINEAR_STEPS as i32 - 1) as usize]
    }

    /// L* (0–100) of a luminance in [0, 1], by table.
    #[inline]
    pub fn lightness(&self, y: f32) -> f32 {
        let i = (y * (Y_STEPS - 1) as f32 + 0.5) as i32;
        self.lightness[i.max(0).min(Y_STEPS as i32 - 1) as usize]
    }
}

/// Rec. 709 / sRGB luminance weights.
pub const LUMA: [f32; 3] = [0.2126, 0.7152, 0.0722];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips() {
        let t = ColorTables::new();
        for v in 0..=255u8 {
            assert_eq!(t.srgb(t.linear(v)), v);
        }
        for l in [0.0f32, 5.0, 8.0, 50.0, 99.0, 100.0] {
            assert!((lightness_of(luminance_of(l)) - l).abs() < 1e-3, "{l}");
        }
        assert!((t.lightness(0.18) - 49.5).abs() < 0.2);
    }
}
