//! The configuration of one drive by SDO, step by step (`docs/protocols/canopen.md` §2.6,
//! §2.7).

use tandem_cia402::ModeOfOperation;
use tandem_cia402::objects as obj;

use crate::config::Settings;
use crate::error::CanOpenError;
use crate::frame::NodeId;
use crate::pdo::{PdoConfig, PdoDirection, SdoWrite, TRANSMISSION_SYNC, mapping_entry};

/// 0x1008 Manufacturer device name (CiA 301, visible string).
pub(super) const DEVICE_NAME: u16 = 0x1008;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Step {
    ReadDeviceType,
    ReadDeviceName,
    ReadModeDisplay,
    Write(SdoWrite, &'static str),
    /// A write that a drive without the object may refuse (SDO abort): it is skipped.
    OptionalWrite(SdoWrite, &'static str),
}

impl Step {
    pub(super) fn what(&self) -> &'static str {
        match self {
            Step::ReadDeviceType => "read 0x1000 device type",
            Step::ReadDeviceName => "read 0x1008 device name",
            Step::ReadModeDisplay => "read 0x6061 mode display",
            Step::Write(_, what) | Step::OptionalWrite(_, what) => what,
        }
    }
}

/// The configuration of one drive, in order (see the module documentation).
pub(super) fn configuration_steps(
    s: &Settings,
    node: NodeId,
    quick_stop: u32,
) -> Result<Vec<Step>, CanOpenError> {
    let pdo = |direction, n, entries: &[u32]| {
        PdoConfig::new(direction, n, node, TRANSMISSION_SYNC, entries)
            .map_err(|e| CanOpenError::Config(tandem_hal::InvalidConfig::new("nodes", e)))
    };
    let rpdo1 = pdo(PdoDirection::Receive, 1, &tandem_cia402::CsvRxPdo::MAPPING)?;
    let tpdo1 = pdo(
        PdoDirection::Transmit,
        1,
        &[
            mapping_entry(obj::STATUSWORD, 0, 16),
            mapping_entry(obj::VELOCITY_ACTUAL, 0, 32),
        ],
    )?;
    let tpdo2 = pdo(
        PdoDirection::Transmit,
        2,
        &[
            mapping_entry(obj::POSITION_ACTUAL, 0, 32),
            mapping_entry(obj::ERROR_CODE, 0, 16),
        ],
    )?;
    let mut steps = vec![
        Step::ReadDeviceType,
        Step::ReadDeviceName,
        Step::Write(
            SdoWrite::u16(obj::HEARTBEAT_PRODUCER, 0, s.heartbeat_ms),
            "write 0x1017 heartbeat period",
        ),
        // The drive watches the master (`docs/protocols/canopen.md` §2.8): its heartbeat
        // within the consumer time, else a quick stop by 0x6007 = 3.
        Step::Write(
            SdoWrite::u32(
                obj::HEARTBEAT_CONSUMER,
                1,
                u32::from(s.master_node.get()) << 16 | u32::from(s.consumer_heartbeat_ms),
            ),
            "write 0x1016:1 consumer heartbeat time",
        ),
        Step::Write(
            SdoWrite::i16(
                obj::ABORT_CONNECTION_OPTION,
                0,
                obj::ABORT_CONNECTION_QUICK_STOP,
            ),
            "write 0x6007 abort connection option 3 (quick stop)",
        ),
        Step::Write(
            SdoWrite::i8(
                obj::MODES_OF_OPERATION,
                0,
                ModeOfOperation::CyclicSynchronousVelocity.raw(),
            ),
            "write 0x6060 mode 9 (CSV)",
        ),
        Step::ReadModeDisplay,
        Step::Write(
            SdoWrite::u32(obj::QUICK_STOP_DECELERATION, 0, quick_stop),
            "write 0x6085 quick-stop deceleration",
        ),
    ];
    for (config, what) in [
        (rpdo1, "map RPDO1 {0x6040, 0x60FF}"),
        (tpdo1, "map TPDO1 {0x6041, 0x606C}"),
        (tpdo2, "map TPDO2 {0x6064, 0x603F}"),
    ] {
        steps.extend(
            config
                .remap_writes()
                .into_iter()
                .map(|w| Step::Write(w, what)),
        );
    }
    // After the remap, which leaves RPDO1 valid: its deadline (CiA 301 RPDO event timer).
    steps.push(Step::OptionalWrite(
        SdoWrite::u16(obj::RPDO1_COMM, 5, s.rpdo_timeout_ms),
        "write 0x1400:5 RPDO1 event timer",
    ));
    Ok(steps)
}
