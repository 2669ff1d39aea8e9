//! The predefined connection set of CiA 301: which service a COB-ID carries
//! (`docs/protocols/canopen.md` §2).

use crate::frame::NodeId;

/// NMT command, master to all nodes.
pub const NMT: u16 = 0x000;
/// SYNC.
pub const SYNC: u16 = 0x080;
/// EMCY base: 0x080 + node.
pub const EMCY: u16 = 0x080;
/// TIME stamp.
pub const TIME: u16 = 0x100;
/// TPDO1..4 bases (node to master): 0x180, 0x280, 0x380, 0x480 + node.
pub const TPDO: [u16; 4] = [0x180, 0x280, 0x380, 0x480];
/// RPDO1..4 bases (master to node): 0x200, 0x300, 0x400, 0x500 + node.
pub const RPDO: [u16; 4] = [0x200, 0x300, 0x400, 0x500];
/// SDO response base (server to client): 0x580 + node.
pub const SDO_TX: u16 = 0x580;
/// SDO request base (client to server): 0x600 + node.
pub const SDO_RX: u16 = 0x600;
/// Heartbeat / boot-up base: 0x700 + node.
pub const HEARTBEAT: u16 = 0x700;
/// LSS master to slave.
pub const LSS_REQUEST: u16 = 0x7E5;
/// LSS slave to master.
pub const LSS_RESPONSE: u16 = 0x7E4;

/// The service of a COB-ID in the predefined connection set.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Cob {
    /// NMT command (0x000).
    Nmt,
    /// SYNC (0x080).
    Sync,
    /// Emergency of a node (0x081..=0x0FF).
    Emcy(NodeId),
    /// TIME (0x100).
    Time,
    /// Transmit PDO `n` (1..=4) of a node.
    Tpdo(u8, NodeId),
    /// Receive PDO `n` (1..=4) of a node.
    Rpdo(u8, NodeId),
    /// SDO response from a node's server (0x581..=0x5FF).
    SdoResponse(NodeId),
    /// SDO request to a node's server (0x601..=0x67F).
    SdoRequest(NodeId),
    /// Heartbeat or boot-up of a node (0x701..=0x77F).
    Heartbeat(NodeId),
    /// LSS (0x7E4, 0x7E5).
    Lss,
    /// Anything else.
    Other(u16),
}

impl Cob {
    /// The service of `id` in the predefined connection set.
    pub fn classify(id: u16) -> Cob {
        let function = id & 0x780;
        let node = (id & 0x7F) as u8;
        let with_node = |f: fn(NodeId) -> Cob| NodeId::new(node).map_or(Cob::Other(id), f);
        match (function, id) {
            (_, NMT) => Cob::Nmt,
            (_, SYNC) => Cob::Sync,
            (_, TIME) => Cob::Time,
            (_, LSS_REQUEST | LSS_RESPONSE) => Cob::Lss,
            (0x080, _) => with_node(Cob::Emcy),
            (0x180, _) => with_node(|n| Cob::Tpdo(1, n)),
            (0x280, _) => with_node(|n| Cob::Tpdo(2, n)),
            (0x380, _) => with_node(|n| Cob::Tpdo(3, n)),
            (0x480, _) => with_node(|n| Cob::Tpdo(4, n)),
            (0x200, _) => with_node(|n| Cob::Rpdo(1, n)),
            (0x300, _) => with_node(|n| Cob::Rpdo(2, n)),
            (0x400, _) => with_node(|n| Cob::Rpdo(3, n)),
            (0x500, _) => with_node(|n| Cob::Rpdo(4, n)),
            (0x580, _) => with_node(Cob::SdoResponse),
            (0x600, _) => with_node(Cob::SdoRequest),
            (0x700, _) => with_node(Cob::Heartbeat),
            _ => Cob::Other(id),
        }
    }
}

/// The default COB-ID of transmit PDO `n` (1..=4) of `node`; `None` for another `n`.
pub fn tpdo(n: u8, node: NodeId) -> Option<u16> {
    TPDO.get(usize::from(n).checked_sub(1)?)
        .map(|base| node.cob(*base))
}

/// The default COB-ID of receive PDO `n` (1..=4) of `node`; `None` for another `n`.
pub fn rpdo(n: u8, node: NodeId) -> Option<u16> {
    RPDO.get(usize::from(n).checked_sub(1)?)
        .map(|base| node.cob(*base))
}
