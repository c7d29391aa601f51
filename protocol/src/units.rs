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

/// Cubic centimetres in a cubic metre (volumes are m³ inside, cm³ in result files).
pub const CM3_PER_M3: f64 = 1e6;

/// Cubic centimetres from cubic metres.
#[inline]
pub fn cm3_from_m3(m3: f64) -> f64 {
    m3 * CM3_PER_M3
}

/// Cubic metres from cubic centimetres: a division, the correctly rounded inverse of
/// [`cm3_from_m3`] (multiplying by 1e-6 instead, itself a rounded constant, comes back an
/// ulp off for about a third of values).
#[inline]
pub fn m3_from_cm3(cm3: f64) -> f64 {
    cm3 / CM3_PER_M3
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
    fn volumes_round_trip_through_cubic_centimetres_within_an_ulp() {
        let mut exact = 0;
        for i in 1..10_000u32 {
            let m3 = f64::from(i) * 3.7e-9 + 1e-7;
            let back = m3_from_cm3(cm3_from_m3(m3));
            assert!((back - m3).abs() <= f64::EPSILON * m3, "{m3:e} → {back:e}");
            exact += u32::from(back == m3);
        }
        assert!(exact > 9_000, "{exact} of 9 999 exact");
        assert_eq!(cm3_from_m3(25e-6), 25.0);
    }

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
