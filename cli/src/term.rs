//! The terminal of the interactive tools (`tandem base jog`, `tandem run`).

/// Puts the terminal in raw mode (keys one at a time, no echo) for as long as it lives, with
/// `stty`, and restores it when dropped.
pub(crate) struct RawTerminal {
    saved: Option<String>,
}

impl RawTerminal {
    pub(crate) fn enter() -> Self {
        let stty = |args: &[&str]| {
            std::process::Command::new("stty")
                .args(args)
                .stdin(std::process::Stdio::inherit())
                .output()
                .ok()
                .filter(|o| o.status.success())
        };
        let saved = stty(&["-g"]).map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
        if saved.is_some() {
            let _ = stty(&["raw", "-echo"]);
        }
        RawTerminal { saved }
    }
}

impl Drop for RawTerminal {
    fn drop(&mut self) {
        if let Some(saved) = &self.saved {
            let _ = std::process::Command::new("stty")
                .arg(saved)
                .stdin(std::process::Stdio::inherit())
                .status();
        }
    }
}
