//! The bring-up tools: the chain scan and one SDO at a time, on a chain left in PRE-OP.

use ethercrab::MainDevice;
use ethercrab::subdevice_group::PreOp;
use futures_lite::future::block_on;
use tandem_hal::Clock;

use crate::bringup::{SubDeviceInfo, state_name};
use crate::config::EthercatBaseConfig;
use crate::error::{EthercatError, bus};
use crate::transport::{Group, MAX_PDI, MAX_SUBDEVICES, Transport, start_master};

/// Discovers the chain on `transport` and lists every SubDevice (`docs/protocols/ethercat.md` §3.2
/// steps 1-8: they end in PRE-OP), with the SM watchdog its registers hold (§3.8). Uses the
/// timeouts of `config`; its drive list is not checked.
///
/// A line with nothing on it answers no frame at all: that is an empty list, not an error.
///
/// # Errors
/// [`EthercatError::Interface`] when the transport does not open, [`EthercatError::Bus`]
/// when discovery fails otherwise.
pub fn scan<C: Clock>(
    transport: Transport,
    clock: &C,
    config: &EthercatBaseConfig,
) -> Result<Vec<SubDeviceInfo>, EthercatError> {
    let found = with_discovered(transport, clock, config, async |md, group| {
        let mut found = Vec::with_capacity(group.len());
        for (index, sd) in group.iter(md).enumerate() {
            let state = sd
                .status()
                .await
                .map_or_else(|e| format!("unknown ({e})"), |(st, _)| state_name(st));
            let mut info = SubDeviceInfo::of(index, &sd, state);
            info.read_watchdog(&sd).await;
            found.push(info);
        }
        Ok(found)
    });
    match found {
        Err(EthercatError::Bus {
            step: DISCOVERING,
            source: ethercrab::error::Error::Timeout(_),
        }) => Ok(Vec::new()),
        other => other,
    }
}

/// The step name of discovery in [`EthercatError::Bus`].
const DISCOVERING: &str = "discovering the chain";

/// Discovers the chain on `transport` (to PRE-OP) with the timeouts of `config`, whatever
/// drives it lists, and runs `work` on the group: what the bring-up tools share.
fn with_discovered<C: Clock, T>(
    transport: Transport,
    clock: &C,
    config: &EthercatBaseConfig,
    work: impl AsyncFnOnce(&MainDevice<'static>, &Group<PreOp>) -> Result<T, EthercatError>,
) -> Result<T, EthercatError> {
    let mut relaxed = config.clone();
    if relaxed.drives.len() < 3 {
        relaxed.drives = vec![crate::ExpectedDrive::default(); 3];
    }
    let s = relaxed.settings()?;
    let master = start_master(transport, &s)?;
    let md = &*master.md;
    let now = || clock.now().as_nanos();
    block_on(async {
        let group = md
            .init_single_group::<MAX_SUBDEVICES, MAX_PDI>(now)
            .await
            .map_err(bus(DISCOVERING))?;
        work(md, &group).await
    })
}

/// The largest value [`sdo_upload`] returns, bytes.
pub const MAX_SDO_UPLOAD: usize = 512;
/// The largest value [`sdo_download`] writes, bytes: ethercrab 0.7.1 writes expedited
/// transfers only (`docs/protocols/ethercat.md` §2.3).
pub const MAX_SDO_DOWNLOAD: usize = 4;

/// One SDO on one SubDevice of a discovered chain, for bring-up: discovery brings the line to
/// PRE-OP (as [`scan`] does), then `work` runs on the SubDevice at `position`.
fn with_subdevice<C: Clock, T>(
    transport: Transport,
    clock: &C,
    config: &EthercatBaseConfig,
    position: usize,
    work: impl AsyncFnOnce(
        &ethercrab::SubDeviceRef<'_, &ethercrab::SubDevice>,
    ) -> Result<T, EthercatError>,
) -> Result<T, EthercatError> {
    with_discovered(transport, clock, config, async |md, group| {
        let found = group.len();
        let sd = group
            .iter(md)
            .nth(position)
            .ok_or(EthercatError::NoSuchSubDevice { position, found })?;
        work(&sd).await
    })
}

/// Reads object `index`:`sub` of the SubDevice at `position` (from 0, chain order) by CoE
/// SDO upload (expedited, normal or segmented), after discovering the chain on `transport`.
/// For bring-up (`tandem ecat sdo read`); the drives stay in PRE-OP.
///
/// # Errors
/// [`EthercatError::NoSuchSubDevice`], [`EthercatError::Bus`] with ethercrab's mailbox error
/// (an SDO abort names the object and the abort code; a value longer than
/// [`MAX_SDO_UPLOAD`] is "too long").
pub fn sdo_upload<C: Clock>(
    transport: Transport,
    clock: &C,
    config: &EthercatBaseConfig,
    position: usize,
    index: u16,
    sub: u8,
) -> Result<Vec<u8>, EthercatError> {
    with_subdevice(transport, clock, config, position, async |sd| {
        let value: heapless::Vec<u8, MAX_SDO_UPLOAD> = sd
            .sdo_read(index, sub)
            .await
            .map_err(bus("the SDO upload"))?;
        Ok(value.to_vec())
    })
}

/// Writes `data` (1 to [`MAX_SDO_DOWNLOAD`] bytes, little-endian as CoE is) to object
/// `index`:`sub` of the SubDevice at `position` by expedited SDO download, after discovering
/// the chain on `transport`. For bring-up (`tandem ecat sdo write`); the drives stay in
/// PRE-OP, where drives accept their configuration.
///
/// # Errors
/// [`EthercatError::SdoLength`] for an empty or longer value,
/// [`EthercatError::NoSuchSubDevice`], [`EthercatError::Bus`] (an SDO abort names the object
/// and the abort code).
pub fn sdo_download<C: Clock>(
    transport: Transport,
    clock: &C,
    config: &EthercatBaseConfig,
    position: usize,
    index: u16,
    sub: u8,
    data: &[u8],
) -> Result<(), EthercatError> {
    let written = match *data {
        [a] => Expedited::One(a),
        [a, b] => Expedited::Two(u16::from_le_bytes([a, b])),
        [a, b, c, d] => Expedited::Four(u32::from_le_bytes([a, b, c, d])),
        _ => return Err(EthercatError::SdoLength { len: data.len() }),
    };
    with_subdevice(transport, clock, config, position, async |sd| {
        let result = match written {
            Expedited::One(v) => sd.sdo_write(index, sub, v).await,
            Expedited::Two(v) => sd.sdo_write(index, sub, v).await,
            Expedited::Four(v) => sd.sdo_write(index, sub, v).await,
        };
        result.map_err(bus("the SDO download"))
    })
}

/// The sizes an expedited download carries (3 bytes is a legal CoE size that ethercrab's
/// typed writes cannot express).
#[derive(Clone, Copy)]
enum Expedited {
    One(u8),
    Two(u16),
    Four(u32),
}
