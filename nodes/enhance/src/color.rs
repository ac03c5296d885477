//! Color-space helpers: sRGB ↔ linear RGB by look-up tables, CIELAB lightness L* of the
//! luminance Y (D65, Rec. 709 primaries).

/// Entries of the linear → sRGB table (linear values are quantized to this many steps).
pub const LINEAR_STEPS: usize = 16384;
/// Entries of the Y → L* table.
pub const Y_STEPS: usize = 16384;

/// Precomputed tables (built once, ~100 KiB).
#[derive(Debug, Clone)]
pub struct ColorTables {
    to_linear: [f32; 256],
    to_srgb: Box<[u8; LINEAR_STEPS]>,
    lightness: Box<[f32; Y_STEPS]>,
    lightness_code: Box<[u8; Y_STEPS]>,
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
#[inline(always)]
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
        let to_srgb = Box::new(std::array::from_fn(|i| {
            (linear_to_srgb(i as f32 / (LINEAR_STEPS - 1) as f32) * 255.0).round().clamp(0.0, 255.0) as u8
        }));
        let lightness: Box<[f32; Y_STEPS]> =
            Box::new(std::array::from_fn(|i| lightness_of(i as f32 / (Y_STEPS - 1) as f32)));
        let lightness_code = Box::new(std::array::from_fn(|i| (lightness[i] * 2.55 + 0.5) as u8));
        ColorTables { to_linear, to_srgb, lightness, lightness_code }
    }

    /// The sRGB → linear table.
    pub fn linear_table(&self) -> &[f32; 256] {
        &self.to_linear
    }

    /// Linear value of an 8-bit sRGB value.
    #[inline]
    pub fn linear(&self, v: u8) -> f32 {
        self.to_linear[v as usize]
    }

    /// 8-bit sRGB of a linear value (clamped to [0, 1]).
    #[inline(always)]
    pub fn srgb(&self, v: f32) -> u8 {
        self.to_srgb[srgb_index(v) as usize % LINEAR_STEPS]
    }

    /// The linear → sRGB table, indexed by [`srgb_index`].
    pub fn srgb_table(&self) -> &[u8; LINEAR_STEPS] {
        &self.to_srgb
    }

    /// L* (0–100) of a luminance in [0, 1], by table.
    #[inline]
    pub fn lightness(&self, y: f32) -> f32 {
        self.lightness[y_index(y) as usize % Y_STEPS]
    }

    /// L* of a luminance in [0, 1] as an 8-bit code, round(L*·2.55), by table.
    #[inline(always)]
    pub fn lightness_code(&self, y: f32) -> u8 {
        self.lightness_code_at(y_index(y))
    }

    /// [`Self::lightness_code`] at a [`y_index`].
    #[inline(always)]
    pub fn lightness_code_at(&self, index: u32) -> u8 {
        self.lightness_code[index as usize % Y_STEPS]
    }
}

/// Rounds a value in [0, 2²²) to the nearest integer (ties to even) by the float trick: adding
/// 1.5·2²³ leaves the integer in the low mantissa bits. Vectorizes where a saturating
/// float → int cast does not.
#[inline(always)]
pub fn round_to_u32(v: f32) -> u32 {
    const MAGIC: f32 = 12_582_912.0;
    (v + MAGIC).to_bits() - MAGIC.to_bits()
}

/// Clamps to [0, 1] with plain comparisons (NaN gives 0).
#[inline(always)]
fn unit(v: f32) -> f32 {
    let v = if v > 0.0 { v } else { 0.0 };
    if v < 1.0 { v } else { 1.0 }
}

/// Index into the Y → L* tables of a luminance, clamped to [0, 1].
#[inline(always)]
pub fn y_index(y: f32) -> u32 {
    round_to_u32(unit(y) * (Y_STEPS - 1) as f32)
}

/// Index into the linear → sRGB table of a linear value, clamped to [0, 1] (NaN gives 0).
#[inline(always)]
pub fn srgb_index(v: f32) -> u32 {
    round_to_u32(unit(v) * (LINEAR_STEPS - 1) as f32)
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
