//! The analog inputs of the emulated ATmega2560: which millivolts make simavr's converter
//! read a given count, and the reference voltage simavr converts against.
//!
//! The chip's datasheet transfer function is `counts = ⌊V_in × 1024 / V_ref⌋`, and the board
//! map's `adc_mv_for_counts` inverts it. simavr's ADC (`avr_adc.c`, as vendored by
//! simavr-ffi 1.2) computes `counts = ⌊mV × 1023 / V_ref⌋` instead, and takes V_ref for the
//! AVcc reference from the firmware's `.mmcu` section (simavr's own ELF metadata), falling
//! back to 3 300 mV when the ELF has none — as a Rust ELF does not. The plant already
//! produces the counts the firmware must read, so the PIL target feeds each count's own
//! millivolts in simavr's transfer function ([`emulated_mv_for_counts`]) rather than the
//! datasheet's; a test checks every count against simavr's real conversion.

use kneexo_protocol::sensor::ADC_MAX;

/// simavr's AVcc when the ELF does not say, mV.
pub const SIMAVR_DEFAULT_VREF_MV: u32 = 3_300;

/// `.mmcu` tag of the AVcc voltage (simavr's `avr_mcu_section.h`, `AVR_MMCU_TAG_AVCC`).
const MMCU_TAG_AVCC: u8 = 4;

/// The count simavr's converter reads for `mv` at the pin against `vref_mv`.
pub fn simavr_counts_for_mv(mv: u32, vref_mv: u32) -> u16 {
    let counts = u64::from(mv) * u64::from(ADC_MAX) / u64::from(vref_mv.max(1));
    counts.min(u64::from(ADC_MAX)) as u16
}

/// The lowest millivolts simavr reads as `counts` against `vref_mv`: `⌈counts × V_ref /
/// 1023⌉` (counts above 1023 clamp).
pub fn emulated_mv_for_counts(counts: u16, vref_mv: u32) -> u32 {
    let c = u64::from(counts.min(ADC_MAX));
    (c * u64::from(vref_mv)).div_ceil(u64::from(ADC_MAX)) as u32
}

/// The AVcc simavr will convert against for this ELF: its `.mmcu` section's AVcc tag, or
/// [`SIMAVR_DEFAULT_VREF_MV`].
pub fn simavr_avcc_mv(elf: &[u8]) -> u32 {
    mmcu_section(elf)
        .and_then(mmcu_avcc_mv)
        .unwrap_or(SIMAVR_DEFAULT_VREF_MV)
}

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?))
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

/// The bytes of the `.mmcu` section of a 32-bit little-endian ELF (the AVR's format).
fn mmcu_section(elf: &[u8]) -> Option<&[u8]> {
    if elf.get(..6)? != b"\x7fELF\x01\x01" {
        return None;
    }
    let shoff = u32_at(elf, 0x20)? as usize;
    let shentsize = usize::from(u16_at(elf, 0x2E)?);
    let shnum = usize::from(u16_at(elf, 0x30)?);
    let shstrndx = usize::from(u16_at(elf, 0x32)?);
    let header = |i: usize| shoff.checked_add(i.checked_mul(shentsize)?);
    let strtab = u32_at(elf, header(shstrndx)? + 16)? as usize;
    (0..shnum).find_map(|i| {
        let h = header(i)?;
        let name = strtab.checked_add(u32_at(elf, h)? as usize)?;
        let name = elf.get(name..)?;
        let end = name.iter().position(|&b| b == 0)?;
        if &name[..end] != b".mmcu" {
            return None;
        }
        let offset = u32_at(elf, h + 16)? as usize;
        let size = u32_at(elf, h + 20)? as usize;
        elf.get(offset..offset.checked_add(size)?)
    })
}

/// The AVcc tag of a `.mmcu` section: a list of (tag, length, value) entries.
fn mmcu_avcc_mv(mut section: &[u8]) -> Option<u32> {
    while let [tag, len, rest @ ..] = section {
        let len = usize::from(*len);
        if *tag == MMCU_TAG_AVCC {
            return u32_at(rest, 0);
        }
        section = rest.get(len..)?;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use kneexo_mega2560_map::{ADC_REFERENCE_MV, adc_mv_for_counts};

    #[test]
    fn every_count_has_millivolts_that_simavr_reads_back_at_either_reference() {
        for vref in [SIMAVR_DEFAULT_VREF_MV, ADC_REFERENCE_MV] {
            for counts in 0..=ADC_MAX {
                let mv = emulated_mv_for_counts(counts, vref);
                assert_eq!(simavr_counts_for_mv(mv, vref), counts, "{counts} at {vref}");
                if counts > 0 {
                    assert_eq!(
                        simavr_counts_for_mv(mv - 1, vref),
                        counts - 1,
                        "the lowest such mV"
                    );
                }
            }
        }
    }

    #[test]
    fn the_datasheet_inverse_is_off_by_one_in_simavr_from_mid_scale() {
        // Why the PIL target does not feed the map's datasheet millivolts: simavr scales by
        // 1023, not 1024, so the upper half of the range would read one count low.
        let wrong: Vec<u16> = (0..=ADC_MAX)
            .filter(|&c| simavr_counts_for_mv(adc_mv_for_counts(c), ADC_REFERENCE_MV) != c)
            .collect();
        assert!(wrong.contains(&ADC_MAX) && wrong.contains(&700));
        assert!(!wrong.contains(&0) && !wrong.contains(&300));
    }

    /// A minimal ELF32 with a section-name table and the given sections.
    fn elf_with(sections: &[(&str, &[u8])]) -> Vec<u8> {
        let mut names = vec![0u8];
        let mut body = Vec::new();
        let mut entries = Vec::new();
        for (name, data) in sections {
            entries.push((
                names.len() as u32,
                0x34 + body.len() as u32,
                data.len() as u32,
            ));
            names.extend_from_slice(name.as_bytes());
            names.push(0);
            body.extend_from_slice(data);
        }
        let strtab_at = 0x34 + body.len() as u32;
        entries.push((0, strtab_at, names.len() as u32));
        body.extend_from_slice(&names);
        let shoff = 0x34 + body.len() as u32;
        let mut elf = vec![0u8; 0x34];
        elf[..6].copy_from_slice(b"\x7fELF\x01\x01");
        elf[0x20..0x24].copy_from_slice(&shoff.to_le_bytes());
        elf[0x2E..0x30].copy_from_slice(&40u16.to_le_bytes());
        elf[0x30..0x32].copy_from_slice(&(entries.len() as u16).to_le_bytes());
        elf[0x32..0x34].copy_from_slice(&((entries.len() - 1) as u16).to_le_bytes());
        elf.extend_from_slice(&body);
        for (name, offset, size) in entries {
            let mut h = [0u8; 40];
            h[0..4].copy_from_slice(&name.to_le_bytes());
            h[16..20].copy_from_slice(&offset.to_le_bytes());
            h[20..24].copy_from_slice(&size.to_le_bytes());
            elf.extend_from_slice(&h);
        }
        elf
    }

    #[test]
    fn the_reference_comes_from_the_mmcu_section_or_defaults_to_3300() {
        let mut mmcu = vec![2u8, 4, 0, 0x24, 0xF4, 0x00];
        mmcu.extend_from_slice(&[MMCU_TAG_AVCC, 4]);
        mmcu.extend_from_slice(&5_000u32.to_le_bytes());
        assert_eq!(
            simavr_avcc_mv(&elf_with(&[(".text", &[0; 8]), (".mmcu", &mmcu)])),
            5_000
        );
        assert_eq!(
            simavr_avcc_mv(&elf_with(&[(".text", &[0; 8])])),
            SIMAVR_DEFAULT_VREF_MV
        );
        assert_eq!(simavr_avcc_mv(b"not an elf"), SIMAVR_DEFAULT_VREF_MV);
    }
}
