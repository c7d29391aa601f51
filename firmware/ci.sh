#!/usr/bin/env bash
# CI of kneexo-firmware: host lints and tests, the Cortex-M build, the ATmega2560 build with
# its RAM and flash budgets, and (when simavr is installed) the step time on the ATmega2560.
#
# Needs: rustup toolchains stable (with rustfmt, clippy) and nightly (with rust-src), target
# thumbv7em-none-eabihf on stable; apt packages gcc-avr avr-libc binutils-avr; optional
# simavr for the timing run. Run from anywhere.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
cd "$here/.."

# fmt, clippy and the host tests run with the whole workspace in .ci/run.
echo "== host: rustdoc"
RUSTDOCFLAGS="-D warnings" cargo doc -p kneexo-firmware --no-deps

echo "== thumbv7em-none-eabihf (stable)"
cargo build -p kneexo-firmware --target thumbv7em-none-eabihf --release

echo "== avr-none, target-cpu=atmega2560 (nightly, -Zbuild-std=core)"
probe="$here/avr-probe"
rustfmt +stable --edition 2024 --check "$probe"/src/lib.rs "$probe"/src/bin/*.rs
(cd "$probe" && CARGO_TARGET_DIR="$probe/target" cargo build --release)
elf="$probe/target/avr-none/release"

# Size of one section of an ELF, bytes (0 when absent).
section() {
    avr-size -A "$1" | awk -v s="$2" '$1 == s { n = $2 } END { print n + 0 }'
}
# The core's share: probe minus the same board without the core (baseline).
ram=$(($(section "$elf/probe.elf" .data) + $(section "$elf/probe.elf" .bss) \
    - $(section "$elf/baseline.elf" .data) - $(section "$elf/baseline.elf" .bss)))
flash=$(($(section "$elf/probe.elf" .text) + $(section "$elf/probe.elf" .data) \
    - $(section "$elf/baseline.elf" .text) - $(section "$elf/baseline.elf" .data)))
echo "core static RAM (.data + .bss): $ram B of 2048 B; core flash (.text + .data image): $flash B of 65536 B"
if [ "$ram" -gt 2048 ] || [ "$flash" -gt 65536 ]; then
    echo "kneexo-firmware is over its ATmega2560 budget" >&2
    exit 1
fi

# What one steptime build reports under simavr (its command paths, its step time with
# deferred framing, where the step frames nothing, and its division check), run once.
steptime_run() {
    timeout 300 simavr -m atmega2560 -f 16000000 "$1/steptime.elf" 2>&1 | tr -d '\033'
}
# The step-time line of that report.
steptime() {
    grep -a -o 'steps=.*faults=[0-9]*' <<<"$1"
}

if command -v simavr >/dev/null; then
    echo "== step time on the ATmega2560 at 16 MHz (simavr, cycle-accurate), bitwise CRC"
    report="$(steptime_run "$elf")"
    line="$(steptime "$report")"
    echo "$line"
    step_worst="$(sed -n 's/.*step_worst_us=\([0-9]*\).*/\1/p' <<<"$line")"
    faults="$(sed -n 's/.*faults=\([0-9]*\).*/\1/p' <<<"$line")"
    # The control step, which frames nothing under deferred framing, must stay well inside
    # the 1 ms period, also in the tick that queues a phase transition's events and frame.
    if [ -z "$step_worst" ] || [ "$step_worst" -gt 900 ] || [ "$faults" != 0 ]; then
        echo "the control step on the ATmega2560 regressed: $line" >&2
        exit 1
    fi
    # The telemetry mean's division, AVR assembly on this target, against the library's.
    quotient="$(grep -a -o 'quotient_checked=[0-9]* quotient_mismatches=[0-9]*' <<<"$report")"
    echo "$quotient"
    if [ -z "$quotient" ] || [ "${quotient##*quotient_mismatches=}" != 0 ]; then
        echo "the AVR division of the mean step time disagrees with the library's: $quotient" >&2
        exit 1
    fi
    echo "== the same with the protocol's crc-table feature (256-entry CRC table in SRAM)"
    table="$probe/target/crc-table"
    (cd "$probe" && CARGO_TARGET_DIR="$table" cargo build --release --features crc-table)
    tram=$(($(section "$table/avr-none/release/probe.elf" .data) + $(section "$table/avr-none/release/probe.elf" .bss) \
        - $(section "$table/avr-none/release/baseline.elf" .data) - $(section "$table/avr-none/release/baseline.elf" .bss)))
    # Budget with the table counted: 3 072 B of the board's 8 KB (its overall budget is 6 KB):
    # the 1 KB table is what frames fit the main loop's slack between ticks with.
    echo "core static RAM with the CRC table: $tram B of 3072 B"
    if [ "$tram" -gt 3072 ]; then
        echo "kneexo-firmware with the CRC table is over its ATmega2560 RAM budget" >&2
        exit 1
    fi
    report="$(steptime_run "$table/avr-none/release")"
    line="$(steptime "$report")"
    echo "$line"
    # One tick per command path (handle_rx of the request frame + step, no interrupts), as
    # the board's crc-table build decodes them.
    grep -a -o 'path [a-z_]*=[0-9]*' <<<"$report" | tr '\n' ' '
    echo
    frame_t="$(sed -n 's/.*frame_telemetry_worst_us=\([0-9]*\).*/\1/p' <<<"$line")"
    frame_o="$(sed -n 's/.*frame_other_worst_us=\([0-9]*\).*/\1/p' <<<"$line")"
    frame_p="$(sed -n 's/.*frame_piece_worst_us=\([0-9]*\).*/\1/p' <<<"$line")"
    # Framing in the main loop, a piece at a time (measured: piece 163 µs, a telemetry
    # frame's pieces 629 µs in all, an event's or answer's 248 µs): a regression gate. The
    # longest piece is a telemetry frame's first, which converts the frame's readings to
    # wire units, the knees' velocities and the mean step time among them (work that left
    # the step); the board schedules it on a time model of its own, starting at 190 µs, and
    # the other pieces on one starting at 130 µs (between.rs).
    if [ -z "$frame_p" ] || [ "$frame_p" -gt 180 ] || [ "$frame_t" -gt 700 ] || [ "$frame_o" -gt 330 ]; then
        echo "framing on the ATmega2560 regressed: $line" >&2
        exit 1
    fi
else
    echo "== simavr not installed: step-time check skipped"
fi
