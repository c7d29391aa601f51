#!/usr/bin/env bash
# Builds the Mega 2560 firmware: the ELF, its Intel HEX for avrdude, the hang-test ELF
# (test build, never for the exo), and checks the budgets:
#   flash (.text + .data image) <= 200 KB of the 256 KB (the bootloader has 8 KB at the top);
#   SRAM: static (.data + .bss + .noinit) + deepest stack <= 6 KB of the 8 KB.
# The stack figure is measured in a run: flash or simulate the hang-test ELF, run a session,
# send a Ping with nonce 0xDEAD_0003 and read the report line on USART1 (`stack_max=`).
# Pass it as STACK_BYTES=<n>; without it the figure below, measured under simavr
# (avr-tester 0.6.4: hello, clear fault, bench mode, armed, 20 valve words, telemetry every
# 10 ms), is used.
# Needs: rustup nightly with rust-src; apt gcc-avr avr-libc binutils-avr.
set -euo pipefail
cd "$(dirname "$0")"
export CARGO_TARGET_DIR="$PWD/target"
out="$CARGO_TARGET_DIR/avr-none/release"
measured_stack_bytes=697
stack_bytes="${STACK_BYTES:-$measured_stack_bytes}"

# The hang-test build first: both builds write the same path, the normal one must stay there.
cargo +nightly build --release --features hang-test
cp "$out/kneexo-mega2560.elf" "$out/kneexo-mega2560-hang-test.elf"
cargo +nightly build --release

for elf in kneexo-mega2560 kneexo-mega2560-hang-test; do
    avr-objcopy -O ihex -R .eeprom "$out/$elf.elf" "$out/$elf.hex"
done

avr-size -A "$out/kneexo-mega2560.elf"
section() { avr-size -A "$out/kneexo-mega2560.elf" | awk -v s="$1" '$1 == s { print $2 }'; }
text=$(section .text); data=$(section .data); bss=$(section .bss); noinit=$(section .noinit)
flash=$((text + data))
static_ram=$((data + bss + ${noinit:-0}))
sram=$((static_ram + stack_bytes))
echo "flash: $flash B (.text $text + .data $data), budget 204800 B"
echo "static RAM: $static_ram B (.data $data + .bss $bss + .noinit ${noinit:-0})"
echo "SRAM with the stack: $sram B (static $static_ram + stack $stack_bytes), budget 6144 B of 8192"
echo "ELF: $out/kneexo-mega2560.elf  HEX: $out/kneexo-mega2560.hex  test build: $out/kneexo-mega2560-hang-test.elf"
status=0
if [ "$flash" -gt 204800 ]; then echo "FAIL: flash over budget" >&2; status=1; fi
if [ "$sram" -gt 6144 ]; then echo "FAIL: SRAM over budget" >&2; status=1; fi
exit $status
