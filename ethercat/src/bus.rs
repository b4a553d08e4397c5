//! The bus as the driver and its start-up both see it: the group in OP ([`Bus`]), each joint's
//! drive on it ([`Axis`]), the sizes and the CiA 402 constants they share (a leaf: it names
//! neither the driver nor the start-up).

use ethercrab::subdevice_group::{HasDc, NoDc, Op};
use ethercrab::{MainDevice, SubDeviceGroup, SubDevicePdi, SubDeviceRef, TxRxResponse};

use crate::units::AxisScale;

/// Most drives on the bus the group holds.
pub const MAX_SUBDEVICES: usize = 8;
/// Process data image size, bytes (3 drives of 5 + 12 bytes with the driver's mapping; a
/// drive's own mapping may be larger).
pub const PDI_LEN: usize = 256;

/// Cyclic synchronous torque mode (0x6060).
pub const MODE_CST: i8 = 10;
/// Device type 0x1000, low word: the CiA 402 profile.
pub const PROFILE_402: u32 = 402;

type GroupDc = SubDeviceGroup<MAX_SUBDEVICES, PDI_LEN, ethercrab::DefaultLock, Op, HasDc>;
type GroupFree = SubDeviceGroup<MAX_SUBDEVICES, PDI_LEN, ethercrab::DefaultLock, Op, NoDc>;
type Pdi<'g> = SubDevicePdi<'g, PDI_LEN, ethercrab::DefaultLock>;

/// The group in OP: with a DC reference clock (its time in every frame), or without one (no
/// drive has DC: SM-synchronous, readings dated by the time asked).
pub(crate) enum Bus {
    Dc(GroupDc),
    Free(GroupFree),
}

impl Bus {
    pub(crate) fn subdevice<'g>(
        &'g self,
        md: &'static MainDevice<'static>,
        index: usize,
    ) -> Result<SubDeviceRef<'static, Pdi<'g>>, ethercrab::error::Error> {
        match self {
            Self::Dc(g) => g.subdevice(md, index),
            Self::Free(g) => g.subdevice(md, index),
        }
    }

    /// One frame: the process data, the DC time (if any drive has a clock), the AL states.
    pub(crate) async fn tx_rx(
        &self,
        md: &'static MainDevice<'static>,
    ) -> Result<TxRxResponse<MAX_SUBDEVICES, Option<u64>>, ethercrab::error::Error> {
        match self {
            Self::Dc(g) => g.tx_rx_sync_system_time(md).await,
            Self::Free(g) => g.tx_rx_sync_system_time(md).await,
        }
    }
}

/// One joint's drive: where it is in the group and its scale.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Axis {
    pub(crate) index: usize,
    pub(crate) scale: AxisScale,
}

/// The working counter of an LRW over drives with `inputs` and `outputs` bytes: +1 for a
/// drive read, +2 for one written.
pub fn expected_wkc(io: impl IntoIterator<Item = (usize, usize)>) -> u16 {
    io.into_iter()
        .map(|(i, o)| u16::from(i > 0) + 2 * u16::from(o > 0))
        .sum()
}
