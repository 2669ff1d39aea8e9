//! Writing to standard output without panicking.
//!
//! `println!` panics when stdout is a closed pipe (`tandem drone decode f | head`) or a full
//! disk. Every line the commands print goes through [`outln!`] and [`out!`] instead, which return
//! an [`OutputError`]; `main` reports it and exits with [`EXIT_OUTPUT_ERROR`].

use std::fmt;
use std::io::{self, Write};

/// The exit code of a command whose output could not be written (`EX_IOERR` of sysexits.h).
pub const EXIT_OUTPUT_ERROR: u8 = 74;

/// Standard output could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write to standard output: {0}")]
pub struct OutputError(pub io::Error);

impl From<io::Error> for OutputError {
    fn from(error: io::Error) -> Self {
        OutputError(error)
    }
}

/// Writes `args` to stdout and flushes, so that an error surfaces at the line that caused it.
///
/// # Errors
/// [`OutputError`] when stdout is closed or full.
pub fn write(args: fmt::Arguments<'_>) -> Result<(), OutputError> {
    let mut stdout = io::stdout().lock();
    stdout.write_fmt(args)?;
    stdout.flush()?;
    Ok(())
}

/// `println!` that returns a [`Result`]`<(), OutputError>` instead of panicking.
macro_rules! outln {
    () => { $crate::out::write(format_args!("\n")) };
    ($($arg:tt)*) => { $crate::out::write(format_args!("{}\n", format_args!($($arg)*))) };
}

/// `print!` that returns a [`Result`]`<(), OutputError>` instead of panicking.
macro_rules! out {
    ($($arg:tt)*) => { $crate::out::write(format_args!($($arg)*)) };
}

pub(crate) use {out, outln};

/// `eprintln!` that never panics: a diagnostic that cannot be written is dropped (stderr has
/// nowhere else to report to), and the command goes on to stop its devices.
macro_rules! errln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr().lock(), $($arg)*);
    }};
}

pub(crate) use errln;
