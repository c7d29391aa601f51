//! The schema id is pinned: when a message's wire layout changes, `SCHEMA_ID` changes with
//! it (it is computed from the schema), and this test fails until the pin, `WIRE.md` and —
//! for a released protocol — `PROTOCOL_VERSION` are updated together.

use kneexo_protocol::{PROTOCOL_VERSION, SCHEMA_ID};

/// The schema id of protocol version 2 as documented in WIRE.md (version 2 changed the
/// framing, not the layout: the link byte under the CRC).
const PINNED_SCHEMA_ID: u32 = 0xdd37_e5c6;

#[test]
fn schema_id_is_pinned_to_the_documented_layout() {
    assert_eq!(
        SCHEMA_ID, PINNED_SCHEMA_ID,
        "the wire layout changed (schema id 0x{SCHEMA_ID:08x}, pinned 0x{PINNED_SCHEMA_ID:08x}): \
         update WIRE.md's vectors and schema id, bump PROTOCOL_VERSION if this layout was \
         released, then move the pin"
    );
    assert_eq!(PROTOCOL_VERSION, 3);
}

#[test]
fn wire_md_states_the_schema_id_and_version() {
    let wire = include_str!("../WIRE.md");
    let id = format!("0x{SCHEMA_ID:08x}");
    assert!(
        wire.contains(&format!("schema id is `{id}`")),
        "WIRE.md must state the schema id {id}"
    );
    assert!(wire.contains(&format!("protocol version is `{PROTOCOL_VERSION}`")));
}
