//! Identification results as files (`kneexo identify pump|volume --out FILE`) and how a
//! plant takes them: a small TOML file with the values (units in the key names), the fit's
//! quality, the target, the date and, on hardware, the firmware's identity. A scenario's
//! `[sim] identified = [...]` names such files; the plant then carries their values with
//! provenance "Measured" (`kneexo_plant_sim::Provenance::Measured`).
//!
//! A pump's k depends on the volume it fills: the plant's pump is defined by Eq. 1 on one
//! PAM (plant-sim's pump module), so a fill of both PAMs (`pams = 2`) is converted to the
//! one-PAM k by the ratio of the two systems' air compliances M′(p), averaged over the
//! fitted curve's pressures: dp/dt = Q(p)/M′(p) with Q(p) = M′₁(p)(p_max − p)/k₁.

use std::path::Path;

use kneexo_plant_sim::Params;
use kneexo_plant_sim::pneumatics::Network;
use kneexo_protocol::units::{cm3_from_m3, m3_from_cm3};
use serde::{Deserialize, Serialize};
use toml::Spanned;

use super::PumpFit;
use super::volume::VolumeFit;
use crate::scenario::{Location, ScenarioError};

/// Who produced a result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The target as `--target` named it.
    pub target: String,
    /// When, UTC (RFC 3339).
    pub date: String,
    /// The firmware's identity (hardware and emulated boards).
    pub firmware: Option<String>,
}

impl Provenance {
    /// Now, on `target`.
    pub fn now(target: String, firmware: Option<String>) -> Provenance {
        let s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        Provenance {
            target,
            date: rfc3339_utc(s),
            firmware,
        }
    }
}

/// `YYYY-MM-DDTHH:MM:SSZ` of a Unix time (the proleptic Gregorian calendar).
pub fn rfc3339_utc(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let rem = unix_s % 86_400;
    // Days since 1970-01-01 to a civil date (Howard Hinnant's algorithm, written out).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// What a result file carries, as written and read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, bound(deserialize = "T: Deserialize<'de>"))]
struct FileBody<T> {
    kind: T,
    target: T,
    date: T,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    firmware: Option<T>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pams: Option<Spanned<u8>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    p_max_bar_gauge: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    k_s: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    r2: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    duration_s: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    samples: Option<Spanned<u64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    dead_volume_cm3: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    residual_cm3: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    quantisation_cm3: Option<Spanned<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    shares: Option<Spanned<u64>>,
}

fn unspanned<T>(v: T) -> Option<Spanned<T>> {
    Some(Spanned::new(0..0, v))
}

fn body(kind: &str, who: &Provenance) -> FileBody<String> {
    FileBody {
        kind: kind.into(),
        target: who.target.clone(),
        date: who.date.clone(),
        firmware: who.firmware.clone(),
        pams: None,
        p_max_bar_gauge: None,
        k_s: None,
        r2: None,
        duration_s: None,
        samples: None,
        dead_volume_cm3: None,
        residual_cm3: None,
        quantisation_cm3: None,
        shares: None,
    }
}

/// Why a result file could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// The file.
    #[error("{path}: {source}")]
    Io {
        /// Where.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Serialising (a value TOML cannot hold).
    #[error("{0}")]
    Toml(#[from] toml::ser::Error),
}

fn write(path: &Path, what: &str, body: &FileBody<String>) -> Result<(), WriteError> {
    let text = format!(
        "# kneexo identify {what}: values measured on the target below; a scenario's\n# [sim] identified = [...] names this file to give its plant these values.\n{}",
        toml::to_string(body)?
    );
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| WriteError::Io {
            path: dir.display().to_string(),
            source,
        })?;
    }
    std::fs::write(path, text).map_err(|source| WriteError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Writes a pump result: the fit of a fill of `pams` PAMs (1 or 2).
pub fn write_pump(
    path: &Path,
    fit: &PumpFit,
    pams: u8,
    who: &Provenance,
) -> Result<(), WriteError> {
    let mut b = body("pump", who);
    b.pams = unspanned(pams);
    b.p_max_bar_gauge = unspanned(fit.p_max_bar);
    b.k_s = unspanned(fit.k_s);
    b.r2 = unspanned(fit.r2);
    b.duration_s = unspanned(fit.duration_s);
    b.samples = unspanned(fit.samples as u64);
    write(path, "pump", &b)
}

/// Writes a volume result.
pub fn write_volume(path: &Path, fit: &VolumeFit, who: &Provenance) -> Result<(), WriteError> {
    let mut b = body("volume", who);
    b.dead_volume_cm3 = unspanned(cm3_from_m3(fit.dead_volume_m3));
    b.residual_cm3 = unspanned(cm3_from_m3(fit.residual_m3));
    b.quantisation_cm3 = unspanned(cm3_from_m3(fit.quantisation_m3));
    b.shares = unspanned(fit.shares.len() as u64);
    write(path, "volume", &b)
}

/// The values a result gives the plant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Values {
    /// Eq. 1 of a fill of `pams` PAMs.
    Pump {
        /// PAMs filled (1 or 2).
        pams: u8,
        /// p_max, bar gauge.
        p_max_bar_gauge: f64,
        /// k of that fill, s.
        k_s: f64,
        /// How long the fitted curve ran, s.
        duration_s: f64,
    },
    /// The cylinder's dead volume.
    Volume {
        /// m³.
        dead_volume_m3: f64,
    },
}

impl Values {
    /// `pump` or `volume`, as the file's `kind` says it.
    pub fn kind(&self) -> &'static str {
        match self {
            Values::Pump { .. } => "pump",
            Values::Volume { .. } => "volume",
        }
    }
}

/// A result file a scenario names, read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Identified {
    /// The file as the scenario names it.
    pub file: String,
    /// Its values.
    #[serde(flatten)]
    pub values: Values,
    /// Where and when it was measured.
    pub provenance: Provenance,
}

/// Largest dead volume a file may give, m³ (the cylinder's own swept volume is 49 cm³).
const MAX_DEAD_VOLUME_M3: f64 = 200e-6;
/// Pump time constants a file may give, s.
const K_RANGE_S: (f64, f64) = (0.05, 200.0);

impl Identified {
    /// Reads `path`; errors name `shown` (the path as the user sees it), with line and
    /// column where the file is at fault.
    pub fn load(path: &Path, shown: &str) -> Result<Identified, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|e| ScenarioError {
            location: Location {
                file: shown.to_string(),
                line: 1,
                col: 1,
            },
            message: format!("cannot read the identification result: {e}"),
        })?;
        Identified::parse(&text, shown)
    }

    /// Parses a result file's text; errors name `shown` with line and column.
    pub fn parse(text: &str, shown: &str) -> Result<Identified, ScenarioError> {
        let at = |text: &str, offset: usize, message: String| ScenarioError {
            location: Location::in_text(text, shown, offset),
            message,
        };
        let text = text.to_string();
        let raw: FileBody<Spanned<String>> = toml::from_str(&text).map_err(|e| {
            at(
                &text,
                e.span().map_or(0, |s| s.start),
                e.message().trim_end().to_string(),
            )
        })?;
        let missing = |key: &str, kind: &str| {
            at(
                &text,
                raw.kind.span().start,
                format!("a `{kind}` result needs `{key}`"),
            )
        };
        let number = |v: &Option<Spanned<f64>>,
                      key: &'static str,
                      kind: &str,
                      lo: f64,
                      hi: f64,
                      unit: &str|
         -> Result<f64, ScenarioError> {
            let v = v.as_ref().ok_or_else(|| missing(key, kind))?;
            let x = *v.get_ref();
            if x.is_finite() && x > lo && x < hi {
                Ok(x)
            } else {
                Err(at(
                    &text,
                    v.span().start,
                    format!("{key} = {x} is outside ({lo}, {hi}) {unit}"),
                ))
            }
        };
        let values = match raw.kind.get_ref().as_str() {
            "pump" => {
                let pams = raw.pams.as_ref().ok_or_else(|| missing("pams", "pump"))?;
                if !matches!(pams.get_ref(), 1 | 2) {
                    return Err(at(
                        &text,
                        pams.span().start,
                        format!("pams = {}: 1 or 2 PAMs on the manifold", pams.get_ref()),
                    ));
                }
                Values::Pump {
                    pams: *pams.get_ref(),
                    p_max_bar_gauge: number(
                        &raw.p_max_bar_gauge,
                        "p_max_bar_gauge",
                        "pump",
                        0.0,
                        10.0,
                        "bar gauge",
                    )?,
                    k_s: number(&raw.k_s, "k_s", "pump", K_RANGE_S.0, K_RANGE_S.1, "s")?,
                    duration_s: number(&raw.duration_s, "duration_s", "pump", 0.0, 1e4, "s")?,
                }
            }
            "volume" => Values::Volume {
                dead_volume_m3: m3_from_cm3(number(
                    &raw.dead_volume_cm3,
                    "dead_volume_cm3",
                    "volume",
                    0.0,
                    cm3_from_m3(MAX_DEAD_VOLUME_M3),
                    "cm³",
                )?),
            },
            other => {
                return Err(at(
                    &text,
                    raw.kind.span().start,
                    format!("unknown kind `{other}`, expected `pump` or `volume`"),
                ));
            }
        };
        Ok(Identified {
            file: shown.to_string(),
            values,
            provenance: Provenance {
                target: raw.target.into_inner(),
                date: raw.date.into_inner(),
                firmware: raw.firmware.map(Spanned::into_inner),
            },
        })
    }

    /// Gives `params` these values, tagged measured.
    pub fn apply(&self, params: &mut Params) {
        match self.values {
            Values::Volume { dead_volume_m3 } => {
                params.cylinder.dead_volume_m3 = dead_volume_m3;
                params.mark_measured("cylinder.dead_volume");
            }
            Values::Pump {
                pams,
                p_max_bar_gauge,
                k_s,
                duration_s,
            } => {
                params.pump.name = "measured";
                params.pump.max_pressure_bar_gauge = p_max_bar_gauge;
                params.pump.time_constant_s = if pams == 2 {
                    k_s * compliance_ratio(params, p_max_bar_gauge, k_s, duration_s)
                } else {
                    k_s
                };
                params.mark_measured("pump.max_pressure");
                params.mark_measured("pump.time_constant");
            }
        }
    }
}

/// Mean over the fitted curve p(t) = p_max (1 − e^(−t/k)), t in [0, duration], of the
/// one-PAM system's air compliance over the two-PAM system's (both at ambient temperature,
/// the PAMs unloaded). With parameters the plant refuses, 1.
fn compliance_ratio(params: &Params, p_max_bar: f64, k_s: f64, duration_s: f64) -> f64 {
    let Ok(network) = Network::new(params) else {
        return 1.0;
    };
    let rt = network.gas.r * network.gas.ambient_k;
    let shared = (params.network.manifold_volume_m3 + params.network.pump_line_volume_m3) / rt;
    const POINTS: usize = 200;
    (0..POINTS)
        .map(|i| {
            let t = duration_s * (i as f64 + 0.5) / POINTS as f64;
            let p =
                kneexo_protocol::units::ATMOSPHERE_PA + p_max_bar * 1e5 * (1.0 - (-t / k_s).exp());
            let pam = network.pam.point(rt, p, 0.0).dmass_dpressure;
            (pam + shared) / (2.0 * pam + shared)
        })
        .sum::<f64>()
        / POINTS as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unix_times_become_utc_dates() {
        assert_eq!(rfc3339_utc(0), "1970-01-01T00:00:00Z");
        // 2000-02-29 (a leap day of a century leap year) 12:34:56.
        assert_eq!(rfc3339_utc(951_827_696), "2000-02-29T12:34:56Z");
        assert_eq!(rfc3339_utc(4_102_444_799), "2099-12-31T23:59:59Z");
    }
}
