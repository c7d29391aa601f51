//! A cycle-exact profiler of an ATmega2560 ELF under simavr: where a function's time goes,
//! by function (inclusive and self) and optionally by source line.
//!
//! ```sh
//! cargo run --release -p kneexo-harness --features avr --example avr_profile -- \
//!     ELF [--root NAME] [--lines] [--pick LO_US,HI_US] [--skip N] [--max-s S]
//! ```
//!
//! It runs the ELF alone (no plant: meant for the self-contained `firmware/avr-probe`
//! `steptime` build, whose inputs are synthetic) one instruction at a time, keeps a shadow
//! call stack from the `CALL`/`RCALL`/`ICALL`/`EICALL` and `RET`/`RETI` it executes (and the
//! jumps into the interrupt vector table), and counts every cycle while a function whose
//! demangled name contains `--root` (default `Controller>::step`, as `rustc-demangle` writes the method) is on the stack. Reported:
//! the root's calls (count, p50/p90/p99/max µs), each function's inclusive and self time per
//! root call, and the breakdown of one call — the longest after the first `--skip` calls, or
//! with `--pick` the first whose time lies in `[LO, HI]` µs. `--lines` adds that call's time
//! by source line (innermost inlined frames first; a library routine without line tables,
//! such as `memcpy` or `__mulsi3`, is charged to the line that called it): build the ELF with
//! `CARGO_PROFILE_RELEASE_DEBUG=line-tables-only`, which changes no code. Needs `avr-nm`
//! and `avr-addr2line` (apt `binutils-avr`).
//!
//! `firmware/README.md` ("Where a tick's time goes") shows its use on the step.

use std::collections::HashMap;
use std::ffi::CString;
use std::io::Write;
use std::process::{Command, Stdio};

use anyhow::{Context, Result, bail, ensure};
use kneexo_mega2560_map::CPU_HZ;
use simavr_ffi as ffi;

/// End of the ATmega2560's interrupt vector table (57 vectors of 4 bytes), byte address.
const VECTORS_END: u32 = 57 * 4;
const CYCLES_PER_US: f64 = CPU_HZ as f64 / 1e6;

struct Options {
    elf: String,
    root: String,
    lines: bool,
    pick: Option<(f64, f64)>,
    skip: usize,
    max_cycles: u64,
}

fn options() -> Result<Options> {
    let mut args = std::env::args().skip(1);
    let mut o = Options {
        elf: String::new(),
        root: "Controller>::step".into(),
        lines: false,
        pick: None,
        skip: 0,
        max_cycles: 60 * u64::from(CPU_HZ),
    };
    while let Some(a) = args.next() {
        let mut value = |name: &str| args.next().with_context(|| format!("{name} needs a value"));
        match a.as_str() {
            "--root" => o.root = value("--root")?,
            "--lines" => o.lines = true,
            "--skip" => o.skip = value("--skip")?.parse().context("--skip N")?,
            "--max-s" => {
                let s: f64 = value("--max-s")?.parse().context("--max-s S")?;
                o.max_cycles = (s * f64::from(CPU_HZ)) as u64;
            }
            "--pick" => {
                let v = value("--pick")?;
                let (lo, hi) = v.split_once(',').context("--pick LO_US,HI_US")?;
                o.pick = Some((lo.parse()?, hi.parse()?));
            }
            _ if a.starts_with("--") => bail!("unknown option {a}"),
            _ => o.elf = a,
        }
    }
    ensure!(
        !o.elf.is_empty(),
        "usage: avr_profile ELF [--root NAME] [--lines] [--pick LO,HI] [--skip N] [--max-s S]"
    );
    Ok(o)
}

/// The ELF's code symbols, sorted by address, demangled.
struct Symbols {
    start: Vec<u32>,
    name: Vec<String>,
    /// A routine with no line tables (libgcc, avr-libc, compiler_builtins).
    library: Vec<bool>,
}

impl Symbols {
    fn read(elf: &str) -> Result<Symbols> {
        let out = Command::new("avr-nm")
            .args(["-n", "--defined-only", elf])
            .output()
            .context("running avr-nm (apt binutils-avr)")?;
        ensure!(out.status.success(), "avr-nm failed on {elf}");
        let mut list: Vec<(u32, String)> = Vec::new();
        for line in String::from_utf8_lossy(&out.stdout).lines() {
            let mut it = line.splitn(3, ' ');
            let (Some(addr), Some(kind), Some(raw)) = (it.next(), it.next(), it.next()) else {
                continue;
            };
            let Ok(addr) = u32::from_str_radix(addr, 16) else {
                continue;
            };
            // Code only: data symbols live at 0x800000 and above in avr-nm's view.
            if matches!(kind, "t" | "T" | "W" | "w") && addr < 0x80_0000 {
                list.push((addr, format!("{:#}", rustc_demangle::demangle(raw))));
            }
        }
        list.sort();
        let library = list
            .iter()
            .map(|(_, n)| {
                n.starts_with("__") || n.starts_with("mem") || n.contains("compiler_builtins")
            })
            .collect();
        let (start, name) = list.into_iter().unzip();
        Ok(Symbols {
            start,
            name,
            library,
        })
    }

    /// The function holding byte address `pc`.
    fn of(&self, pc: u32) -> Option<usize> {
        match self.start.binary_search(&pc) {
            Ok(i) => Some(i),
            Err(0) => None,
            Err(i) => Some(i - 1),
        }
    }

    fn name(&self, f: Option<usize>) -> &str {
        f.map_or("?", |i| &self.name[i])
    }
}

/// Cycles of one root call, per function (inclusive) and per charged address.
#[derive(Default)]
struct Call {
    total: u64,
    inclusive: HashMap<Option<usize>, u64>,
    by_address: HashMap<u32, u64>,
}

fn main() -> Result<()> {
    let o = options()?;
    let symbols = Symbols::read(&o.elf)?;
    let is_root: Vec<bool> = symbols.name.iter().map(|n| n.contains(&o.root)).collect();
    ensure!(
        is_root.iter().any(|&r| r),
        "no function in {} matches {:?}",
        o.elf,
        o.root
    );
    let root = |f: Option<usize>| f.is_some_and(|i| is_root[i]);

    // SAFETY: simavr's C API used as documented: an MCU made by name, initialised, the
    // firmware loaded, then run one instruction per `avr_run`; the flash pointer and the pc
    // are read between instructions, within the flash simavr allocated for the MCU.
    let avr = unsafe {
        let mut firmware: ffi::elf_firmware_t = std::mem::zeroed();
        let path = CString::new(o.elf.as_str())?;
        ensure!(
            ffi::elf_read_firmware(path.as_ptr(), &mut firmware) == 0,
            "simavr cannot read {}",
            o.elf
        );
        let mcu = CString::new("atmega2560")?;
        let avr = ffi::avr_make_mcu_by_name(mcu.as_ptr());
        ensure!(!avr.is_null(), "simavr has no atmega2560");
        ffi::avr_init(avr);
        firmware.frequency = CPU_HZ;
        (*avr).frequency = CPU_HZ;
        ffi::avr_load_firmware(avr, &mut firmware);
        avr
    };

    let mut stack: Vec<(Option<usize>, u32)> = Vec::new(); // (caller, call site)
    let mut calls: Vec<u64> = Vec::new();
    let mut all = Call::default();
    let mut self_cycles: HashMap<Option<usize>, u64> = HashMap::new();
    let mut entered: HashMap<Option<usize>, u64> = HashMap::new();
    let mut current = Call::default();
    let mut chosen = Call::default();
    let mut was_active = false;
    let mut seen: Vec<Option<usize>> = Vec::new();
    loop {
        // SAFETY: see above; `pc` is within the flash image (simavr stops on a bad pc).
        let (pc, op, before) = unsafe {
            let pc = (*avr).pc;
            let flash = (*avr).flash;
            let op = u16::from_le_bytes([*flash.add(pc as usize), *flash.add(pc as usize + 1)]);
            (pc, op, (*avr).cycle)
        };
        // SAFETY: see above.
        let (state, cycles, next_pc) = unsafe {
            let state = ffi::avr_run(avr);
            (state, (*avr).cycle - before, (*avr).pc)
        };
        let here = symbols.of(pc);
        let active = root(here) || stack.iter().any(|&(f, _)| root(f));
        if was_active && !active {
            let call = std::mem::take(&mut current);
            calls.push(call.total);
            let eligible = calls.len() > o.skip;
            let better = match o.pick {
                Some((lo, hi)) => {
                    let us = call.total as f64 / CYCLES_PER_US;
                    chosen.total == 0 && (lo..=hi).contains(&us)
                }
                None => call.total > chosen.total,
            };
            if eligible && better {
                chosen = call;
            }
        }
        was_active = active;
        if active {
            // A library routine's cycles go to the line that called it.
            let in_library = here.is_some_and(|i| symbols.library[i]);
            let charged = if in_library
                && let Some(&(_, site)) = stack
                    .iter()
                    .rev()
                    .find(|(f, _)| f.is_some_and(|i| !symbols.library[i]))
            {
                site
            } else {
                pc
            };
            *current.by_address.entry(charged).or_default() += cycles;
            *self_cycles.entry(here).or_default() += cycles;
            current.total += cycles;
            all.total += cycles;
            seen.clear();
            for f in stack.iter().map(|&(f, _)| f).chain(std::iter::once(here)) {
                if !seen.contains(&f) {
                    seen.push(f);
                    *current.inclusive.entry(f).or_default() += cycles;
                    *all.inclusive.entry(f).or_default() += cycles;
                }
            }
        }
        let call =
            (op & 0xFE0E) == 0x940E || (op & 0xF000) == 0xD000 || op == 0x9509 || op == 0x9519;
        let ret = op == 0x9508 || op == 0x9518;
        if call {
            if active {
                *entered.entry(symbols.of(next_pc)).or_default() += 1;
            }
            stack.push((here, pc));
        } else if ret {
            stack.pop();
        } else if next_pc < VECTORS_END && pc >= VECTORS_END {
            stack.push((here, pc)); // an interrupt
        }
        let done = state == ffi::cpu_Done as i32 || state == ffi::cpu_Crashed as i32;
        // SAFETY: see above.
        if done || unsafe { (*avr).cycle } > o.max_cycles {
            break;
        }
    }
    ensure!(!calls.is_empty(), "{:?} was never called", o.root);

    let n = calls.len() as f64;
    let us = |c: u64| c as f64 / CYCLES_PER_US;
    let mut sorted = calls.clone();
    sorted.sort_unstable();
    let q = |f: f64| us(sorted[((sorted.len() - 1) as f64 * f) as usize]);
    println!(
        "{} calls of {:?}: mean {:.1} µs, p50 {:.1}, p90 {:.1}, p99 {:.1}, max {:.1}",
        calls.len(),
        o.root,
        us(all.total) / n,
        q(0.5),
        q(0.9),
        q(0.99),
        q(1.0)
    );
    println!("\nper call, µs: inclusive, self, calls made — function");
    let mut rows: Vec<_> = all.inclusive.iter().collect();
    rows.sort_by(|a, b| b.1.cmp(a.1));
    for (f, c) in rows.iter().take(40) {
        println!(
            "{:8.1} {:7.1} {:6.2}  {}",
            us(**c) / n,
            us(*self_cycles.get(f).unwrap_or(&0)) / n,
            *entered.get(f).unwrap_or(&0) as f64 / n,
            symbols.name(**f)
        );
    }
    println!(
        "\none call: {:.1} µs, inclusive by function",
        us(chosen.total)
    );
    let mut rows: Vec<_> = chosen.inclusive.iter().collect();
    rows.sort_by(|a, b| b.1.cmp(a.1));
    for (f, c) in rows.iter().take(30) {
        println!("{:8.1}  {}", us(**c), symbols.name(**f));
    }
    if o.lines {
        println!("\none call, µs by source line (innermost inlined frames first)");
        for (line, c) in lines(&o.elf, &chosen.by_address)?.iter().take(60) {
            println!("{:8.2}  {line}", us(*c));
        }
    }
    Ok(())
}

/// Cycles by source line: `avr-addr2line -a -i` of every charged address, up to three
/// inlined frames joined with `<`.
fn lines(elf: &str, by_address: &HashMap<u32, u64>) -> Result<Vec<(String, u64)>> {
    let mut child = Command::new("avr-addr2line")
        .args(["-a", "-i", "-e", elf])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .context("running avr-addr2line (apt binutils-avr)")?;
    let input: String = by_address.keys().map(|a| format!("{a:x}\n")).collect();
    child
        .stdin
        .take()
        .context("addr2line stdin")?
        .write_all(input.as_bytes())?;
    let out = child.wait_with_output()?;
    let mut chains: HashMap<u32, Vec<String>> = HashMap::new();
    let mut address = 0;
    for l in String::from_utf8_lossy(&out.stdout).lines() {
        if let Some(hex) = l.strip_prefix("0x") {
            address = u32::from_str_radix(hex, 16)?;
            chains.entry(address).or_default();
        } else if let Some(chain) = chains.get_mut(&address) {
            let short = l.rsplit("/src/").next().unwrap_or(l);
            chain.push(
                short
                    .split(" (discriminator")
                    .next()
                    .unwrap_or(short)
                    .to_string(),
            );
        }
    }
    let mut by_line: HashMap<String, u64> = HashMap::new();
    for (a, c) in by_address {
        let key = chains.get(a).map_or("?".into(), |c| {
            c.iter().take(3).cloned().collect::<Vec<_>>().join(" < ")
        });
        *by_line.entry(key).or_default() += c;
    }
    let mut rows: Vec<_> = by_line.into_iter().collect();
    rows.sort_by_key(|row| std::cmp::Reverse(row.1));
    Ok(rows)
}
