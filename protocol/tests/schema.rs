//! The schema id is pinned: when a message's wire layout changes, `SCHEMA_ID` changes with
//! it (it is computed from the schema), and this test fails until the pin, `WIRE.md` and —
//! for a released protocol — `PROTOCOL_VERSION` are updated together.

use kneexo_protocol::{PROTOCOL_VERSION, SCHEMA_ID};

/// The schema id of protocol version 3 as documented in WIRE.md.
const PINNED_SCHEMA_ID: u32 = 0x7006_873e;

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

/// The schema block of WIRE.md §10, definition by definition: a definition starts on a
/// line at the block's indentation, a line indented further continues it.
fn wire_md_schema() -> Vec<(String, String)> {
    let wire = include_str!("../WIRE.md");
    let start = wire
        .find("```schema\n")
        .expect("WIRE.md has a schema block")
        + 10;
    let end = start + wire[start..].find("```").unwrap();
    let mut defs: Vec<(String, String)> = Vec::new();
    let indent = |l: &str| l.len() - l.trim_start().len();
    let block: Vec<&str> = wire[start..end]
        .lines()
        .filter(|l| !l.trim().is_empty())
        .collect();
    let base = indent(block[0]);
    for line in block {
        if indent(line) > base {
            let last = &mut defs
                .last_mut()
                .expect("a continuation after a definition")
                .1;
            last.push(' ');
            last.push_str(line.trim());
        } else if let Some((name, body)) = line.split_once(" = ") {
            defs.push((name.trim().to_string(), body.to_string()));
        }
    }
    defs
}

/// Tokens of a definition's body: words (names, numbers) and single punctuation marks.
fn tokens(body: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut word = String::new();
    for c in body.chars() {
        if c.is_alphanumeric() || c == '_' {
            word.push(c);
            continue;
        }
        if !word.is_empty() {
            out.push(std::mem::take(&mut word));
        }
        if !c.is_whitespace() {
            out.push(c.to_string());
        }
    }
    if !word.is_empty() {
        out.push(word);
    }
    out
}

/// FNV-1a-64 over bytes, from `state`.
fn fnv(mut state: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        state ^= u64::from(b);
        state = state.wrapping_mul(0x0000_0100_0000_01b3);
    }
    state
}

/// Hashes the type at `toks[*at..]` as WIRE.md §10 says, expanding named definitions in
/// place; advances `at` past it.
fn hash_type(
    state: u64,
    toks: &[String],
    at: &mut usize,
    defs: &std::collections::HashMap<String, Vec<String>>,
) -> u64 {
    let expect = |at: &mut usize, t: &str| {
        assert_eq!(toks[*at], t, "schema block: expected {t} at token {}", *at);
        *at += 1;
    };
    let word = toks[*at].clone();
    *at += 1;
    let tag = |b: u8| fnv(state, &[b]);
    match word.as_str() {
        "bool" => tag(0x11),
        "u8" => tag(0x3D),
        "i16" => tag(0x1D),
        "i32" => tag(0x0D),
        "u16" => tag(0x83),
        "u32" => tag(0xD3),
        "u64" => tag(0x13),
        "Option" => {
            expect(at, "<");
            let s = hash_type(tag(0x6D), toks, at, defs);
            expect(at, ">");
            s
        }
        "newtype" => {
            expect(at, "(");
            let s = hash_type(tag(0x9D), toks, at, defs);
            expect(at, ")");
            s
        }
        "[" => {
            // `[T; N]`: a tuple of N times T.
            let elem = *at;
            let mut probe = elem;
            hash_type(0, toks, &mut probe, defs);
            expect(&mut probe, ";");
            let n: usize = toks[probe].parse().expect("an array length");
            probe += 1;
            expect(&mut probe, "]");
            let mut s = tag(0xA7);
            for _ in 0..n {
                let mut each = elem;
                s = hash_type(s, toks, &mut each, defs);
            }
            *at = probe;
            s
        }
        "(" => {
            let mut s = tag(0xA7);
            loop {
                s = hash_type(s, toks, at, defs);
                if toks[*at] == ")" {
                    *at += 1;
                    return s;
                }
                expect(at, ",");
            }
        }
        "struct" => {
            expect(at, "{");
            fields(tag(0x7F), toks, at, defs)
        }
        "enum" => {
            expect(at, "{");
            let mut s = tag(0xE9);
            loop {
                let name = toks[*at].clone();
                *at += 1;
                s = fnv(s, name.as_bytes());
                s = match toks[*at].as_str() {
                    "(" => {
                        *at += 1;
                        let s = hash_type(fnv(s, &[0xDF]), toks, at, defs);
                        expect(at, ")");
                        s
                    }
                    "{" => {
                        *at += 1;
                        fields(fnv(s, &[0x67]), toks, at, defs)
                    }
                    _ => fnv(s, &[0xB5]),
                };
                match toks[*at].as_str() {
                    "}" => {
                        *at += 1;
                        return s;
                    }
                    _ => expect(at, ","),
                }
            }
        }
        name => {
            let body = defs
                .get(name)
                .unwrap_or_else(|| panic!("schema block: {name} is not defined"));
            let mut inner = 0;
            let s = hash_type(state, body, &mut inner, defs);
            assert_eq!(inner, body.len(), "schema block: trailing tokens in {name}");
            s
        }
    }
}

/// `name: type` pairs up to the closing brace, each as its name's bytes, then its type.
fn fields(
    mut s: u64,
    toks: &[String],
    at: &mut usize,
    defs: &std::collections::HashMap<String, Vec<String>>,
) -> u64 {
    loop {
        if toks[*at] == "}" {
            *at += 1;
            return s;
        }
        let name = toks[*at].clone();
        assert_eq!(toks[*at + 1], ":", "schema block: field {name}");
        *at += 2;
        s = hash_type(fnv(s, name.as_bytes()), toks, at, defs);
        if toks[*at] == "," {
            *at += 1;
        }
    }
}

/// WIRE.md §10 gives the schema id's algorithm and its input, the schema block: computed
/// here from the page alone (its own parser and FNV-1a), it is the id the Rust definitions
/// give.
#[test]
fn the_schema_id_recomputed_from_wire_md_is_the_schema_id() {
    let defs: std::collections::HashMap<String, Vec<String>> = wire_md_schema()
        .into_iter()
        .map(|(name, body)| (name, tokens(&body)))
        .collect();
    assert_eq!(defs.len(), 46, "every type of the six message sets");
    let root = vec!["WireSchema".to_string()];
    let mut at = 0;
    let basis = 0xcbf2_9ce4_8422_2325;
    let wide = hash_type(fnv(basis, b"kneexo"), &root, &mut at, &defs);
    let id = (wide as u32) ^ ((wide >> 32) as u32);
    assert_eq!(
        id, SCHEMA_ID,
        "0x{id:08x} from WIRE.md, 0x{SCHEMA_ID:08x} from the code"
    );
}
