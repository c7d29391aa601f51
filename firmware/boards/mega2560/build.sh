#!/usr/bin/env bash
# Builds the Mega 2560 firmware: the ELF, its Intel HEX for avrdude, the hang-test ELF
# (test build, never for the exo), and checks the budgets:
#   flash (.text + .data image) <= 200 KB of the 256 KB (the bootloader has 8 KB at the top);
#   static SRAM (.data + .bss + .noinit) <= 6 KB of the 8 KB.
# The SRAM budget with the stack (static + deepest stack <= 6 KB) is checked with the stack
# measured, not assumed: the processor-in-the-loop test
# `the_static_ram_and_the_deepest_stack_fit_six_of_the_eight_kilobytes`
# (`cargo test --release -p kneexo-harness --features avr --test avr`) runs the hang-test ELF
# through every kind of tick and reads its painted-stack report.
# Needs: rustup nightly with rust-src; apt gcc-avr avr-libc binutils-avr.
set -euo pipefail
cd "$(dirname "$0")"
export CARGO_TARGET_DIR="$PWD/target"
out="$CARGO_TARGET_DIR/avr-none/release"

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
echo "flash: $flash B (.text $text + .data $data), budget 204800 B"
echo "static RAM: $static_ram B (.data $data + .bss $bss + .noinit ${noinit:-0})"
echo "static SRAM budget 6144 B of 8192 (the stack is measured by the PIL test)"
echo "ELF: $out/kneexo-mega2560.elf  HEX: $out/kneexo-mega2560.hex  test build: $out/kneexo-mega2560-hang-test.elf"
status=0
if [ "$flash" -gt 204800 ]; then echo "FAIL: flash over budget" >&2; status=1; fi
if [ "$static_ram" -gt 6144 ]; then echo "FAIL: static SRAM over budget" >&2; status=1; fi
exit $status
