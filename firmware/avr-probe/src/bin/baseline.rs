//! The probe board without the core: the same inputs read, the safe state driven, the
//! received bytes echoed. Its size is subtracted from `probe`'s.
#![no_std]
#![no_main]

use kneexo_avr_probe::ProbeBoard;
use kneexo_firmware::Board;
use kneexo_protocol::Actuators;

#[unsafe(no_mangle)]
extern "C" fn main() -> ! {
    let mut board = ProbeBoard;
    let mut buf = [0u8; 8];
    loop {
        board.wait_tick();
        let _ = board.now_us();
        let sample = board.read_sensors();
        let word = (sample.pressure_adc ^ sample.angle_counts[0]) as u8 & 0;
        board.drive(Actuators::from_bits(word).unwrap_or(Actuators::SAFE));
        let n = board.receive(&mut buf);
        board.transmit(&buf[..n]);
    }
}

// avr-libc's `memcpy`/`memset`, as `probe` links them, so the core's share compares alike.
#[link(name = "c")]
unsafe extern "C" {}
