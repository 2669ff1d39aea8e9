//! The user's SDO transfers, one per drive at a time, run beside the configuration and the
//! cycle on the drive's SDO client (`docs/protocols/canopen.md` §2.5).

use tandem_hal::MonoTime;

use super::Session;
use crate::error::CanOpenError;
use crate::frame::CanFrame;
use crate::sdo::{SdoError, SdoOutcome};

/// An SDO transfer asked for through [`Session::sdo_upload`] or [`Session::sdo_download`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub(super) enum UserSdo {
    Upload(u16, u8),
    Download(u16, u8, Vec<u8>),
}

impl Session {
    /// Queues an SDO read of `index:sub` from the drive of `wheel`; it runs once the drive is
    /// started and its SDO client is free, and [`take_sdo_result`](Session::take_sdo_result)
    /// hands out the outcome.
    ///
    /// # Errors
    /// [`CanOpenError::NotReady`] for an unknown wheel or while another user transfer of
    /// that wheel is queued or running.
    pub fn sdo_upload(&mut self, wheel: usize, index: u16, sub: u8) -> Result<(), CanOpenError> {
        self.queue_user_sdo(wheel, UserSdo::Upload(index, sub))
    }

    /// Queues an SDO write of `data` (little-endian for numbers; segmented beyond 4 bytes) to
    /// `index:sub` of the drive of `wheel`, as [`sdo_upload`](Session::sdo_upload).
    ///
    /// # Errors
    /// As [`sdo_upload`](Session::sdo_upload).
    pub fn sdo_download(
        &mut self,
        wheel: usize,
        index: u16,
        sub: u8,
        data: &[u8],
    ) -> Result<(), CanOpenError> {
        self.queue_user_sdo(wheel, UserSdo::Download(index, sub, data.to_vec()))
    }

    /// The outcome of the user transfer of `wheel`, once it has ended.
    pub fn take_sdo_result(&mut self, wheel: usize) -> Option<Result<SdoOutcome, SdoError>> {
        self.drives.get_mut(wheel)?.user_result.take()
    }

    fn queue_user_sdo(&mut self, wheel: usize, request: UserSdo) -> Result<(), CanOpenError> {
        let d = self.drives.get_mut(wheel).ok_or(CanOpenError::NotReady {
            command: "sdo",
            reason: "no such wheel",
        })?;
        if d.user_request.is_some() || d.user_in_flight {
            return Err(CanOpenError::NotReady {
                command: "sdo",
                reason: "a transfer of this wheel is queued or running",
            });
        }
        d.user_request = Some(request);
        d.user_result = None;
        Ok(())
    }

    /// Starts a queued user transfer when the drive is started and its client is free.
    pub(super) fn issue_user_sdo(
        &mut self,
        i: usize,
        now: MonoTime,
        out: &mut impl FnMut(CanFrame),
    ) {
        let Some(d) = self.drives.get_mut(i) else {
            return;
        };
        if !d.exchanging() || !d.sdo.is_idle() {
            return;
        }
        let Some(request) = d.user_request.take() else {
            return;
        };
        let started = match &request {
            UserSdo::Upload(index, sub) => d.sdo.upload(*index, *sub, now),
            UserSdo::Download(index, sub, data) => d.sdo.download(*index, *sub, data, now),
        };
        match started {
            Ok(frame) => {
                d.user_in_flight = true;
                out(frame);
            }
            Err(e) => d.user_result = Some(Err(e)),
        }
    }
}
