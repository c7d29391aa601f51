//! `docs/HARDWARE.md`'s wiring table and [`WIRING`] hold the same rows, in the same order.

use kneexo_mega2560_map::{Side, Signal, WIRING};

/// The table's text of a signal.
fn describe(signal: Signal) -> String {
    match signal {
        Signal::Pressure => "manifold pressure transducer (0.5–4.5 V)".into(),
        Signal::Force(Side::Left) => "left cylinder load-cell amplifier (0.5–4.5 V)".into(),
        Signal::Force(Side::Right) => "right cylinder load-cell amplifier (0.5–4.5 V)".into(),
        Signal::Sda => "I²C SDA to the TCA9548A".into(),
        Signal::Scl => "I²C SCL to the TCA9548A".into(),
        Signal::Gate { bit, load } => format!("MOSFET gate, actuator bit {bit}: {load}"),
        Signal::Rx => "USART0 RX (from the USB bridge)".into(),
        Signal::Tx => "USART0 TX (to the USB bridge)".into(),
    }
}

/// The rows of the table under the `## Wiring` heading: (Arduino pin, port pin, signal).
fn doc_rows() -> Vec<[String; 3]> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../docs/HARDWARE.md");
    let text = std::fs::read_to_string(path).expect("docs/HARDWARE.md");
    let section = text
        .split("\n## Wiring")
        .nth(1)
        .expect("a ## Wiring section");
    section
        .lines()
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
        .skip(2) // header and separator
        .map(|l| {
            let cells: Vec<String> = l
                .trim_matches('|')
                .split('|')
                .map(|c| c.trim().trim_matches('`').to_string())
                .collect();
            assert_eq!(cells.len(), 3, "three columns: {l}");
            [cells[0].clone(), cells[1].clone(), cells[2].clone()]
        })
        .collect()
}

#[test]
fn the_wiring_table_is_the_map() {
    let expected: Vec<[String; 3]> = WIRING
        .iter()
        .map(|w| {
            [
                w.arduino_pin.to_string(),
                w.port_pin.to_string(),
                describe(w.signal),
            ]
        })
        .collect();
    let documented = doc_rows();
    for row in &expected {
        assert!(
            documented.contains(row),
            "missing from docs/HARDWARE.md: {row:?}"
        );
    }
    for row in &documented {
        assert!(expected.contains(row), "not in WIRING: {row:?}");
    }
    assert_eq!(documented, expected, "same order");
}
