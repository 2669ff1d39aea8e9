//! Where the frames go: ethercrab's PDU loop on a raw socket or any other pump, and the
//! master both the bring-up tools and the base start on it.

use core::time::Duration;
use std::io;
use std::sync::Arc;

use ethercrab::subdevice_group::NoDc;
use ethercrab::{
    DefaultLock, MainDevice, MainDeviceConfig, PduRx, PduStorage, PduTx, RetryBehaviour,
    SubDeviceGroup, Timeouts,
};
use futures_lite::future::block_on;

use crate::config::Settings;
use crate::error::EthercatError;

/// SubDevices one group holds at most (a power of two, `docs/protocols/ethercat.md` §2.1).
pub const MAX_SUBDEVICES: usize = 16;
/// Process-image bytes one group holds at most.
pub const MAX_PDI: usize = 512;
/// Frames in flight at most (a power of two below 256).
const FRAMES: usize = 16;
/// Ethernet frame bytes per frame slot: a standard 1500-byte MTU frame.
const FRAME_DATA: usize = PduStorage::element_size(1100);
/// ethercrab's PDU storage as this driver sizes it.
pub type Storage = PduStorage<FRAMES, FRAME_DATA>;
/// How often ethercrab polls a SubDevice while it waits for a state or the EEPROM.
pub(crate) const WAIT_LOOP_DELAY: Duration = Duration::from_millis(1);

pub(crate) type Group<S, DC = NoDc> = SubDeviceGroup<MAX_SUBDEVICES, MAX_PDI, DefaultLock, S, DC>;

/// Something that keeps moving frames between ethercrab's PDU loop and the wire for as long
/// as it lives (a thread handle, an emulator link).
pub type PduPump = Box<dyn Send>;

/// Starts a PDU pump on the two ends of ethercrab's PDU loop.
pub type PumpStarter =
    Box<dyn FnOnce(PduTx<'static>, PduRx<'static>) -> io::Result<PduPump> + Send>;

/// Where the frames go.
pub enum Transport {
    /// A raw socket (AF_PACKET, EtherType 0x88A4) on this network interface, driven by
    /// ethercrab's `tx_rx_task` on its own thread. Needs root or CAP_NET_RAW.
    Interface(String),
    /// Any other pump, e.g. an in-process emulator (`docs/protocols/ethercat.md` §3.7 (1)).
    Custom(PumpStarter),
}

impl Transport {
    /// A custom pump from a closure.
    pub fn custom(
        start: impl FnOnce(PduTx<'static>, PduRx<'static>) -> io::Result<PduPump> + Send + 'static,
    ) -> Self {
        Transport::Custom(Box::new(start))
    }
}

impl core::fmt::Debug for Transport {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Transport::Interface(name) => f.debug_tuple("Interface").field(name).finish(),
            Transport::Custom(_) => f.write_str("Custom(..)"),
        }
    }
}

/// The ethercrab master and its PDU loop, the part discovery and the base share.
pub(crate) struct Master {
    pub(crate) md: Arc<MainDevice<'static>>,
    _pump: PduPump,
}

pub(crate) fn start_master(transport: Transport, s: &Settings) -> Result<Master, EthercatError> {
    // The PDU loop borrows its storage for as long as the master lives; leaking one storage
    // (about 18 KiB) per master gives it the 'static lifetime ethercrab's threads need.
    let storage: &'static Storage = Box::leak(Box::new(Storage::new()));
    let (tx, rx, pdu_loop) = storage.try_split().map_err(|()| EthercatError::Stopped {
        reason: "the PDU storage was split twice".to_string(),
    })?;
    let pump = match transport {
        Transport::Interface(interface) => spawn_raw_socket(&interface, tx, rx)?,
        Transport::Custom(start) => start(tx, rx).map_err(|e| EthercatError::Interface {
            interface: "custom transport".to_string(),
            reason: e.to_string(),
        })?,
    };
    let timeouts = Timeouts {
        state_transition: s.state_timeout,
        pdu: s.pdu_timeout,
        wait_loop_delay: WAIT_LOOP_DELAY,
        mailbox_response: s.mailbox_timeout,
        eeprom: s.eeprom_timeout,
        ..Timeouts::default()
    };
    let config = MainDeviceConfig {
        dc_static_sync_iterations: s.dc_sync_iterations,
        retry_behaviour: RetryBehaviour::None,
    };
    Ok(Master {
        md: Arc::new(MainDevice::new(pdu_loop, timeouts, config)),
        _pump: pump,
    })
}

/// ethercrab's raw-socket task on its own thread. The thread stays parked after the master
/// is dropped (ethercrab stops it only through its unsafe `release`); it ends with the
/// process.
fn spawn_raw_socket(
    interface: &str,
    tx: PduTx<'static>,
    rx: PduRx<'static>,
) -> Result<PduPump, EthercatError> {
    let open_error = |e: io::Error| EthercatError::Interface {
        interface: interface.to_string(),
        reason: e.to_string(),
    };
    let task = ethercrab::std::tx_rx_task(interface, tx, rx).map_err(open_error)?;
    let thread = std::thread::Builder::new()
        .name(format!("ethercat-{interface}"))
        .spawn(move || {
            let _ = block_on(task);
        })
        .map_err(open_error)?;
    Ok(Box::new(thread))
}
