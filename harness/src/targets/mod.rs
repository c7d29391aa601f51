//! What a session runs against: one [`transport::Transport`] trait for every target — the
//! in-process virtual exo ([`sim`]: the host core and the plant on a modelled serial
//! [`line`]), the board firmware in an emulator beside the plant ([`avr`], behind the cargo
//! feature `avr`), a serial port (the exo, or a served virtual exo) and TCP ([`remote`], with
//! a served simulator's control channel). [`emulated_board`] is the one way into the
//! emulator, with or without the feature, so that a build without it says in one line how
//! to get it.

#[cfg(feature = "avr")]
pub mod avr;
pub mod line;
pub mod remote;
pub mod sim;
pub mod transport;

use std::path::{Path, PathBuf};

use kneexo_plant_sim::Params;

use crate::targets::sim::Exo;

/// Errors of opening a target.
#[derive(Debug, thiserror::Error)]
pub enum TargetError {
    /// This build has no emulator.
    #[cfg(not(feature = "avr"))]
    #[error(
        "`--target avr` needs kneexo built with the `avr` feature: `cargo build --release --features avr` (simavr's build needs the Debian packages libelf-dev libclang-dev pkg-config zlib1g-dev libzstd-dev)"
    )]
    AvrUnavailable,
    /// The ELF is not there.
    #[error(
        "no board firmware at {0}: build it with `cd firmware/boards/mega2560 && CARGO_TARGET_DIR=$PWD/target cargo build --release`, or name one with `--target avr:PATH.elf`"
    )]
    ElfMissing(PathBuf),
    /// The emulated board could not start.
    #[cfg(feature = "avr")]
    #[error(transparent)]
    Board(#[from] crate::targets::sim::ExoError),
}

/// The board crate's release ELF in this workspace.
pub fn default_elf() -> PathBuf {
    let harness = Path::new(env!("CARGO_MANIFEST_DIR"));
    harness
        .parent()
        .unwrap_or(harness)
        .join("firmware/boards/mega2560/target/avr-none/release/kneexo-mega2560.elf")
}

/// The board firmware at `elf` (default: [`default_elf`]) in the emulator, booted against
/// a plant with `params` and `seed`.
pub fn emulated_board(
    elf: Option<&Path>,
    params: Params,
    seed: u64,
) -> Result<Box<dyn Exo>, TargetError> {
    let path = elf.map_or_else(default_elf, Path::to_path_buf);
    #[cfg(feature = "avr")]
    {
        if !path.is_file() {
            return Err(TargetError::ElfMissing(path));
        }
        Ok(Box::new(avr::EmulatedBoard::load(&path, params, seed)?))
    }
    #[cfg(not(feature = "avr"))]
    {
        let _ = (path, params, seed);
        Err(TargetError::AvrUnavailable)
    }
}
