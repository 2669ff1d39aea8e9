//! [`Navdata`] to packet, the emulator's side.

use super::wire::{Layout, Wire, Writer};
use super::{
    CHECKSUM_LEN, CHECKSUM_TAG, Gps, GpsFix, GpsFw247, HEADER_LEN, NAVDATA_HEADER, Navdata,
    NavdataEncodeError, checksum,
};

/// Length of the packet [`encode`] writes for `navdata`, bytes.
pub fn encoded_len(navdata: &Navdata) -> usize {
    fn len<T: Layout>(option: &Option<T>) -> usize {
        option.as_ref().map_or(0, |_| usize::from(T::SIZE))
    }
    let gps = match navdata.gps {
        None => 0,
        Some(Gps::Fw248(_)) => usize::from(GpsFix::SIZE),
        Some(Gps::Fw247(_)) => usize::from(GpsFw247::SIZE),
    };
    HEADER_LEN
        + len(&navdata.demo)
        + len(&navdata.time)
        + len(&navdata.raw_measures)
        + len(&navdata.phys_measures)
        + len(&navdata.gyros_offsets)
        + len(&navdata.euler_angles)
        + len(&navdata.pwm)
        + len(&navdata.altitude)
        + len(&navdata.watchdog)
        + len(&navdata.pressure_raw)
        + len(&navdata.magneto)
        + len(&navdata.wind_speed)
        + len(&navdata.kalman_pressure)
        + len(&navdata.wifi)
        + gps
        + CHECKSUM_LEN
}

fn write_layout<T: Layout>(w: &mut Writer<'_>, option: &Option<T>) -> Option<()> {
    if let Some(value) = option {
        T::TAG.write(w)?;
        T::SIZE.write(w)?;
        value.write(w)?;
    }
    Some(())
}

/// Encodes `navdata` into the front of `out` (`docs/protocols/ardrone.md` §3.2): the header with
/// [`NAVDATA_HEADER`] and the vision flag as 1 or 0, every `Some` option in tag order with its
/// layout's size, then the checksum option; returns the length written. `option_count`,
/// `skipped_options` and `checksum` are ignored (decode computes them, see
/// [`Navdata::normalised`]). Floats are written bit for bit (NaN included).
pub fn encode(navdata: &Navdata, out: &mut [u8]) -> Result<usize, NavdataEncodeError> {
    let needed = encoded_len(navdata);
    let too_small = NavdataEncodeError::BufferTooSmall {
        needed,
        available: out.len(),
    };
    let Some((packet, _)) = out.split_at_mut_checked(needed) else {
        return Err(too_small);
    };
    let (body, cks) = packet
        .split_at_mut_checked(needed - CHECKSUM_LEN)
        .ok_or(too_small)?;
    write_body(navdata, &mut Writer { out: body }).ok_or(too_small)?;
    let sum = checksum(body);
    let mut w = Writer { out: cks };
    CHECKSUM_TAG
        .write(&mut w)
        .and_then(|()| (CHECKSUM_LEN as u16).write(&mut w))
        .and_then(|()| sum.write(&mut w))
        .ok_or(too_small)?;
    Ok(needed)
}

fn write_body(n: &Navdata, w: &mut Writer<'_>) -> Option<()> {
    NAVDATA_HEADER.write(w)?;
    n.state.0.write(w)?;
    n.sequence.write(w)?;
    u32::from(n.vision_defined).write(w)?;
    write_layout(w, &n.demo)?;
    write_layout(w, &n.time)?;
    write_layout(w, &n.raw_measures)?;
    write_layout(w, &n.phys_measures)?;
    write_layout(w, &n.gyros_offsets)?;
    write_layout(w, &n.euler_angles)?;
    write_layout(w, &n.pwm)?;
    write_layout(w, &n.altitude)?;
    write_layout(w, &n.watchdog)?;
    write_layout(w, &n.pressure_raw)?;
    write_layout(w, &n.magneto)?;
    write_layout(w, &n.wind_speed)?;
    write_layout(w, &n.kalman_pressure)?;
    write_layout(w, &n.wifi)?;
    match &n.gps {
        None => {}
        Some(Gps::Fw248(fix)) => write_layout(w, &Some(*fix))?,
        Some(Gps::Fw247(gps)) => write_layout(w, &Some(*gps))?,
    }
    Some(())
}
