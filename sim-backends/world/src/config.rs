//! Configuration validation, shared with the rest of the workspace through [`tandem_hal::config`].

pub(crate) use tandem_hal::config::{InvalidConfig, finite, in_range, non_negative, positive};
