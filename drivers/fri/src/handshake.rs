//! tandem's KRL handshake (`docs/protocols/fri.md` §2.4): how the remote asks the KRL program
//! on the robot controller for command mode (`friStart`) and monitor mode (`friStop`), over the
//! KRL integer arrays that every FRI datagram carries. FRI itself defines no such handshake;
//! the KRL program on the controller must implement this one (the emulated KRC does).

/// `$FRI_FRM_INT[16]` (`krl_out().int[15]` on the remote): the remote's request.
pub const KRL_REQUEST_INDEX: usize = 15;
/// `$FRI_TO_INT[16]` (`krl_to_remote().int[15]` on the KRC): the KRL program's acknowledgement.
pub const KRL_ACK_INDEX: usize = 15;
/// The remote's request "command mode, please": the KRL program calls `friStart`.
pub const KRL_REQUEST_COMMAND: i32 = 10;
/// The remote's request "monitor mode, please": the KRL program calls `friStop`.
pub const KRL_REQUEST_MONITOR: i32 = 20;
/// The acknowledgement "in command mode".
pub const KRL_ACK_COMMAND: i32 = 20;
/// The acknowledgement "in monitor mode" (also set at `friOpen`).
pub const KRL_ACK_MONITOR: i32 = 10;
