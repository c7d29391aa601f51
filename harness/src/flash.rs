//! `kneexo flash`: writes the board firmware's Intel HEX onto the exo's Arduino Mega 2560 with
//! `avrdude` and then confirms, over the same port, that the board boots into the firmware
//! this harness speaks to: a hello answered with the host's protocol version and schema id,
//! and the firmware version, board and reset cause it reports.
//!
//! The Mega's stock bootloader speaks STK500v2, which avrdude calls programmer `wiring`; the
//! bootloader runs after every reset, and opening the USB serial port resets the board (the
//! ATmega16U2 pulses the reset line on DTR), so the confirmation waits for the bootloader to
//! hand over before it sends its hello. The confirmation is an ordinary session on the
//! device link and keeps its trace like every other.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use kneexo_protocol::{HelloReply, PROTOCOL_VERSION, SCHEMA_ID};

use crate::ports::{ARDUINO_VID, MEGA_2560_PIDS};
use crate::session::{Interrupt, Session, SessionError};
use crate::targets::transport::{DEFAULT_BAUD, SerialTransport, Transport, TransportError};
use crate::trace::{FORMAT, FORMAT_VERSION, Header, Record, TraceError, TraceWriter};

/// The HEX the board's build script writes, relative to the workspace root.
pub const DEFAULT_HEX: &str =
    "firmware/boards/mega2560/target/avr-none/release/kneexo-mega2560.hex";

/// How long the board may take from the port's opening (which resets it) until its firmware
/// answers: the bootloader waits about a second for a programmer before it starts the
/// application.
pub const BOOT_WAIT_S: f64 = 2.5;

/// Errors of `kneexo flash`.
#[derive(Debug, thiserror::Error)]
pub enum FlashError {
    /// No port was given and none with a Mega 2560's USB id is attached.
    #[error(
        "no Arduino Mega 2560 found (USB id 2341:0042 or 2341:0010): plug it in, or name its port with --port (see `kneexo ports`)"
    )]
    NoBoard,
    /// No port was given and several boards are attached.
    #[error("several Arduino Mega 2560 boards are attached ({0}): name one with --port")]
    SeveralBoards(String),
    /// Listing the serial ports failed.
    #[error("cannot list serial ports: {0}")]
    Ports(#[from] serialport::Error),
    /// The HEX file is missing.
    #[error("{}: no such firmware image; build it with `bash firmware/boards/mega2560/build.sh`", .0.display())]
    NoHex(PathBuf),
    /// avrdude could not be started.
    #[error("cannot run `{program}`: {source} (Debian: apt-get install avrdude)")]
    Avrdude {
        /// The program.
        program: String,
        /// Why.
        source: std::io::Error,
    },
    /// avrdude ran and failed.
    #[error("`{command}` failed with {status}")]
    AvrdudeFailed {
        /// The command line.
        command: String,
        /// Its exit status.
        status: std::process::ExitStatus,
    },
    /// The port could not be opened after flashing.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The confirmation's trace could not be written.
    #[error(transparent)]
    Trace(#[from] TraceError),
    /// The board did not answer the hello as expected.
    #[error("after flashing, {port}: {source}")]
    Confirm {
        /// The port.
        port: String,
        /// Why.
        source: SessionError,
    },
}

/// What `kneexo flash` does.
#[derive(Debug, Clone)]
pub struct FlashOptions {
    /// The serial port; `None`: the one attached Mega 2560.
    pub port: Option<String>,
    /// The Intel HEX to write.
    pub hex: PathBuf,
    /// The avrdude program to run.
    pub avrdude: String,
    /// Only confirm the handshake; write nothing.
    pub confirm_only: bool,
    /// The confirmation's trace.
    pub trace: PathBuf,
}

/// What the board said after flashing.
#[derive(Debug, Clone)]
pub struct Flashed {
    /// The port.
    pub port: String,
    /// The avrdude command line run (`None` with `confirm_only`).
    pub command: Option<String>,
    /// The board's hello reply.
    pub hello: HelloReply,
    /// The confirmation's trace.
    pub trace: PathBuf,
}

/// avrdude's arguments to write `hex` to the ATmega2560 on `port` through its bootloader:
/// part `atmega2560`, programmer `wiring` (STK500v2), 115 200 baud, no chip erase (`-D`, the
/// bootloader erases page by page), verify after writing (avrdude's default).
pub fn avrdude_args(port: &str, hex: &Path) -> Vec<String> {
    vec![
        "-p".into(),
        "atmega2560".into(),
        "-c".into(),
        "wiring".into(),
        "-P".into(),
        port.into(),
        "-b".into(),
        DEFAULT_BAUD.to_string(),
        "-D".into(),
        "-U".into(),
        format!("flash:w:{}:i", hex.display()),
    ]
}

/// The one attached Mega 2560's port.
pub fn find_board() -> Result<String, FlashError> {
    let boards: Vec<String> = serialport::available_ports()?
        .into_iter()
        .filter(|p| {
            matches!(&p.port_type, serialport::SerialPortType::UsbPort(u)
                if u.vid == ARDUINO_VID && MEGA_2560_PIDS.contains(&u.pid))
        })
        .map(|p| p.port_name)
        .collect();
    match boards.as_slice() {
        [] => Err(FlashError::NoBoard),
        [one] => Ok(one.clone()),
        many => Err(FlashError::SeveralBoards(many.join(", "))),
    }
}

/// Flashes (unless `confirm_only`) and confirms the handshake.
pub fn flash(options: &FlashOptions, interrupt: Interrupt) -> Result<Flashed, FlashError> {
    let port = match &options.port {
        Some(p) => p.clone(),
        None => find_board()?,
    };
    let command = if options.confirm_only {
        None
    } else {
        if !options.hex.is_file() {
            return Err(FlashError::NoHex(options.hex.clone()));
        }
        let args = avrdude_args(&port, &options.hex);
        let line = format!("{} {}", options.avrdude, args.join(" "));
        tracing::info!(command = %line, "flashing");
        let status = Command::new(&options.avrdude)
            .args(&args)
            .status()
            .map_err(|source| FlashError::Avrdude {
                program: options.avrdude.clone(),
                source,
            })?;
        if !status.success() {
            return Err(FlashError::AvrdudeFailed {
                command: line,
                status,
            });
        }
        Some(line)
    };
    let hello = confirm(&port, &options.trace, interrupt)?;
    Ok(Flashed {
        port,
        command,
        hello,
        trace: options.trace.clone(),
    })
}

/// Opens `port`, lets the board boot, and runs the handshake, tracing it into `trace`.
pub fn confirm(port: &str, trace: &Path, interrupt: Interrupt) -> Result<HelloReply, FlashError> {
    let mut transport = SerialTransport::open(port, DEFAULT_BAUD)?;
    wait_for_boot(&mut transport)?;
    if let Some(dir) = trace.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| TraceError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
    }
    let header = Header {
        format: FORMAT.into(),
        format_version: FORMAT_VERSION,
        scenario: "flash-confirm".into(),
        scenario_file: String::new(),
        scenario_source: String::new(),
        target: transport.describe(),
        seed: 0,
        harness_version: env!("CARGO_PKG_VERSION").into(),
        protocol_version: PROTOCOL_VERSION,
        schema_id: SCHEMA_ID,
        firmware_sha256: None,
        emulator: None,
        unlike_sim: Vec::new(),
        identified: Vec::new(),
        started_unix_s: Some(
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0),
        ),
    };
    let mut writer = TraceWriter::create(trace, header)?;
    let result = {
        let mut session = Session::new(&mut transport, &mut writer, interrupt);
        let hello = session.handshake();
        // A hello opens a session; leave the board as a session's end leaves it.
        let safe = session.make_safe();
        hello.and_then(|h| safe.map(|()| h))
    };
    let reason = match &result {
        Ok(_) => "completed".to_string(),
        Err(e) => format!("failed: {e}"),
    };
    writer.write(&Record::End {
        t: transport.now_s(),
        reason,
    })?;
    writer.flush()?;
    result.map_err(|source| FlashError::Confirm {
        port: port.to_string(),
        source,
    })
}

/// Reads and drops what the board sends while it boots, until it has been quiet for a
/// moment after [`BOOT_WAIT_S`] or its first bytes (the boot delimiter) arrived and stopped.
fn wait_for_boot(transport: &mut SerialTransport) -> Result<(), FlashError> {
    let start = Instant::now();
    let deadline = Duration::from_secs_f64(BOOT_WAIT_S);
    let mut heard = false;
    let mut junk = Vec::new();
    while start.elapsed() < deadline {
        junk.clear();
        let until = transport.now_s() + 0.05;
        transport.wait(until, &mut junk)?;
        if !junk.is_empty() {
            heard = true;
        } else if heard {
            break;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn avrdude_writes_the_hex_through_the_stk500v2_bootloader_without_erasing_it() {
        let args = avrdude_args("/dev/ttyACM0", Path::new("fw.hex"));
        let line = args.join(" ");
        assert_eq!(
            line,
            "-p atmega2560 -c wiring -P /dev/ttyACM0 -b 115200 -D -U flash:w:fw.hex:i"
        );
    }

    #[test]
    fn a_missing_image_says_how_to_build_it_and_runs_nothing() {
        let options = FlashOptions {
            port: Some("/dev/null-port".into()),
            hex: PathBuf::from("/nonexistent/kneexo-mega2560.hex"),
            avrdude: "/nonexistent/avrdude".into(),
            confirm_only: false,
            trace: PathBuf::from("/nonexistent/trace.jsonl"),
        };
        let err = flash(&options, Interrupt::new()).unwrap_err();
        assert!(matches!(err, FlashError::NoHex(_)), "{err}");
        assert!(err.to_string().contains("build.sh"), "{err}");
    }
}
