//! The SDO server: expedited and segmented upload and download, one transfer at a time, and the
//! CiA 301 abort codes (`docs/protocols/canopen.md` §2.5).

use tandem_hal::MonoTime;

use tandem_canopen::cob;
use tandem_canopen::frame::CanFrame;
use tandem_canopen::nmt::NmtState;
use tandem_canopen::sdo::{SdoAbortCode, abort_bytes, command, initiate_bytes, multiplexer};

use crate::dictionary::{USER_DATA_MAX, Value};
use crate::node::DriveNode;

#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum ServerTransfer {
    Idle,
    Upload {
        index: u16,
        sub: u8,
        data: Vec<u8>,
        offset: usize,
        toggle: bool,
    },
    Download {
        index: u16,
        sub: u8,
        size: Option<u32>,
        data: Vec<u8>,
        toggle: bool,
    },
}

impl DriveNode {
    fn sdo_reply(&mut self, data: [u8; 8]) {
        let id = self.node.cob(cob::SDO_TX);
        if let Ok(f) = CanFrame::with_data8(id, data) {
            self.push(f);
        }
    }

    fn sdo_abort(&mut self, index: u16, sub: u8, code: SdoAbortCode) {
        self.server = ServerTransfer::Idle;
        self.stats.sdo_aborts += 1;
        self.sdo_reply(abort_bytes(index, sub, code));
    }

    pub(crate) fn on_sdo(&mut self, frame: &CanFrame, _now: MonoTime) {
        let Ok(data) = <[u8; 8]>::try_from(frame.data()) else {
            self.stats.malformed += 1;
            return;
        };
        if !matches!(
            self.nmt,
            Some(NmtState::PreOperational | NmtState::Operational)
        ) {
            return;
        }
        self.stats.sdo_requests += 1;
        let cmd = data[0];
        let (index, sub) = multiplexer(&data);
        match cmd >> 5 {
            // Initiate download.
            1 => self.initiate_download(cmd, index, sub, &data),
            // Download segment.
            0 => self.download_segment(cmd, &data),
            // Initiate upload.
            2 => self.initiate_upload(index, sub),
            // Upload segment.
            3 => self.upload_segment(cmd),
            // Abort: the transfer ends, no answer.
            4 => self.server = ServerTransfer::Idle,
            // Block transfers and anything else.
            _ => self.sdo_abort(index, sub, SdoAbortCode::BadCommand),
        }
    }

    fn initiate_download(&mut self, cmd: u8, index: u16, sub: u8, data: &[u8; 8]) {
        let [_, _, _, _, d @ ..] = *data;
        if let Some(size) = tandem_canopen::sdo::expedited_len(cmd) {
            // Size not indicated: the object's own length.
            let len = size.unwrap_or_else(|| Self::natural_len(index, sub).unwrap_or(4).min(4));
            let value = d.get(..len).unwrap_or(&[]);
            match self.write(index, sub, value) {
                Ok(()) => {
                    self.server = ServerTransfer::Idle;
                    self.sdo_reply(initiate_bytes(
                        command::DOWNLOAD_RESPONSE,
                        index,
                        sub,
                        [0; 4],
                    ));
                }
                Err(code) => self.sdo_abort(index, sub, code),
            }
            return;
        }
        // Segmented: check the object can take it before accepting.
        // Segmented: bit 0 says whether d holds the total size.
        let sized = cmd & 0x01 != 0;
        let size = sized.then(|| u32::from_le_bytes(d));
        if let Err(code) = self.check_writable(index, sub, size.map(|s| s as usize)) {
            self.sdo_abort(index, sub, code);
            return;
        }
        self.server = ServerTransfer::Download {
            index,
            sub,
            size,
            data: Vec::new(),
            toggle: false,
        };
        self.sdo_reply(initiate_bytes(
            command::DOWNLOAD_RESPONSE,
            index,
            sub,
            [0; 4],
        ));
    }

    fn download_segment(&mut self, cmd: u8, data: &[u8; 8]) {
        let ServerTransfer::Download {
            index,
            sub,
            size,
            data: mut got,
            toggle,
        } = core::mem::replace(&mut self.server, ServerTransfer::Idle)
        else {
            self.sdo_abort(0, 0, SdoAbortCode::BadCommand);
            return;
        };
        if (cmd & command::TOGGLE != 0) != toggle {
            self.sdo_abort(index, sub, SdoAbortCode::ToggleNotAlternated);
            return;
        }
        let len = 7 - usize::from((cmd >> 1) & 7);
        let last = cmd & 0x01 != 0;
        let [_, segment @ ..] = *data;
        got.extend_from_slice(segment.get(..len).unwrap_or(&[]));
        let limit = size.map_or(USER_DATA_MAX, |s| s as usize);
        if got.len() > limit {
            self.sdo_abort(index, sub, SdoAbortCode::LengthTooHigh);
            return;
        }
        if last {
            if size.is_some_and(|s| s as usize != got.len()) {
                self.sdo_abort(index, sub, SdoAbortCode::LengthMismatch);
                return;
            }
            if let Err(code) = self.write(index, sub, &got) {
                self.sdo_abort(index, sub, code);
                return;
            }
        } else {
            self.server = ServerTransfer::Download {
                index,
                sub,
                size,
                data: got,
                toggle: !toggle,
            };
        }
        let t = if toggle { command::TOGGLE } else { 0 };
        self.sdo_reply([command::DOWNLOAD_SEGMENT_RESPONSE | t, 0, 0, 0, 0, 0, 0, 0]);
    }

    fn initiate_upload(&mut self, index: u16, sub: u8) {
        let value = match self.read(index, sub) {
            Ok(Value::Small(bytes, len)) => Ok((bytes, len, None)),
            Ok(Value::Bytes(b)) if b.len() <= 4 => {
                let mut bytes = [0u8; 4];
                if let Some(dst) = bytes.get_mut(..b.len()) {
                    dst.copy_from_slice(b);
                }
                Ok((bytes, b.len(), None))
            }
            Ok(Value::Bytes(b)) => Ok(([0; 4], b.len(), Some(b.to_vec()))),
            Err(code) => Err(code),
        };
        match value {
            Err(code) => self.sdo_abort(index, sub, code),
            Ok((bytes, len, None)) if len > 0 => {
                self.server = ServerTransfer::Idle;
                self.sdo_reply(initiate_bytes(
                    command::expedited_upload(len),
                    index,
                    sub,
                    bytes,
                ));
            }
            Ok((_, len, long)) => {
                // Segmented (also for an empty domain: size 0, one empty last segment).
                let size = u32::try_from(len).unwrap_or(u32::MAX);
                self.server = ServerTransfer::Upload {
                    index,
                    sub,
                    data: long.unwrap_or_default(),
                    offset: 0,
                    toggle: false,
                };
                self.sdo_reply(initiate_bytes(
                    command::UPLOAD_SEGMENTED,
                    index,
                    sub,
                    size.to_le_bytes(),
                ));
            }
        }
    }

    fn upload_segment(&mut self, cmd: u8) {
        let ServerTransfer::Upload {
            index,
            sub,
            data,
            offset,
            toggle,
        } = core::mem::replace(&mut self.server, ServerTransfer::Idle)
        else {
            self.sdo_abort(0, 0, SdoAbortCode::BadCommand);
            return;
        };
        if (cmd & command::TOGGLE != 0) != toggle {
            self.sdo_abort(index, sub, SdoAbortCode::ToggleNotAlternated);
            return;
        }
        let rest = data.get(offset..).unwrap_or(&[]);
        let len = rest.len().min(7);
        let last = offset + len >= data.len();
        let mut out = [0u8; 8];
        out[0] = command::segment(toggle, len, last);
        if let (Some(dst), Some(src)) = (out.get_mut(1..1 + len), rest.get(..len)) {
            dst.copy_from_slice(src);
        }
        if !last {
            self.server = ServerTransfer::Upload {
                index,
                sub,
                data,
                offset: offset + len,
                toggle: !toggle,
            };
        }
        self.sdo_reply(out);
    }
}
