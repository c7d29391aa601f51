//! Unit conversions: the one place where gauge pressure and bar meet absolute pascals.
//!
//! Inside every kneexo crate pressure is **absolute, in pascals** (`_pa`). Gauge bar
//! (`_bar_gauge`) exists only at the edges: scenario files, reports, the display. Every
//! conversion between the two goes through this module, for `f32` (firmware, wire) and
//! `f64` (host, simulator) alike.

/// Standard atmosphere, Pa. The plant's ambient pressure and the zero of every gauge figure.
pub const ATMOSPHERE_PA: f64 = 101_325.0;
/// [`ATMOSPHERE_PA`] as `f32`, for the firmware.
pub const ATMOSPHERE_PA_F32: f32 = 101_325.0;
/// Pascals per bar.
pub const PA_PER_BAR: f64 = 100_000.0;
/// [`PA_PER_BAR`] as `f32`.
pub const PA_PER_BAR_F32: f32 = 100_000.0;

/// Absolute pressure (Pa) from a gauge pressure in bar.
#[inline]
pub fn pa_from_bar_gauge(bar_gauge: f64) -> f64 {
    bar_gauge * PA_PER_BAR + ATMOSPHERE_PA
}

/// Gauge pressure in bar from an absolute pressure (Pa).
#[inline]
pub fn bar_gauge_from_pa(pa: f64) -> f64 {
    (pa - ATMOSPHERE_PA) / PA_PER_BAR
}

/// Gauge pressure in pascals from an absolute pressure (Pa).
#[inline]
pub fn gauge_pa_from_pa(pa: f64) -> f64 {
    pa - ATMOSPHERE_PA
}

/// `f32` version of [`pa_from_bar_gauge`].
#[inline]
pub fn pa_from_bar_gauge_f32(bar_gauge: f32) -> f32 {
    bar_gauge * PA_PER_BAR_F32 + ATMOSPHERE_PA_F32
}

/// `f32` version of [`bar_gauge_from_pa`].
#[inline]
pub fn bar_gauge_from_pa_f32(pa: f32) -> f32 {
    (pa - ATMOSPHERE_PA_F32) / PA_PER_BAR_F32
}

/// Radians from degrees (the display and scenario files use degrees).
#[inline]
pub fn rad_from_deg(deg: f64) -> f64 {
    deg.to_radians()
}

/// Degrees from radians.
#[inline]
pub fn deg_from_rad(rad: f64) -> f64 {
    rad.to_degrees()
}

/// Absolute pressure in whole pascals, as carried on the wire, from a gauge figure in bar.
/// Saturates at the `u32` range; negative absolute pressures become 0.
#[inline]
pub fn wire_pa_from_bar_gauge(bar_gauge: f64) -> u32 {
    let pa = pa_from_bar_gauge(bar_gauge);
    if pa <= 0.0 {
        0
    } else if pa >= u32::MAX as f64 {
        u32::MAX
    } else {
        (pa + 0.5) as u32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gauge_and_absolute_round_trip() {
        assert_eq!(pa_from_bar_gauge(0.0), ATMOSPHERE_PA);
        assert_eq!(pa_from_bar_gauge(3.2), 421_325.0);
        assert!((bar_gauge_from_pa(421_325.0) - 3.2).abs() < 1e-12);
        assert_eq!(wire_pa_from_bar_gauge(3.2), 421_325);
        assert_eq!(wire_pa_from_bar_gauge(-5.0), 0);
        assert!((bar_gauge_from_pa_f32(pa_from_bar_gauge_f32(1.85)) - 1.85).abs() < 1e-5);
    }
}
