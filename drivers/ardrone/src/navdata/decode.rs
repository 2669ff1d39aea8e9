//! Packet to [`Navdata`].

use super::wire::{Layout, Reader};
use super::{Gps, Navdata, NavdataError, RawOption, options, tag};

/// Decodes a known option's leading layout; firmware may append fields, so a larger size is
/// fine (`docs/protocols/ardrone.md` §3.5), a smaller one an error.
fn read_layout<T: Layout>(option: &RawOption<'_>) -> Result<T, NavdataError> {
    let size = u16::try_from(option.size()).unwrap_or(u16::MAX);
    let error = NavdataError::OptionLayout {
        tag: option.tag,
        size,
        needed: T::SIZE,
    };
    if size < T::SIZE {
        return Err(error);
    }
    T::read(&mut Reader {
        bytes: option.data(),
    })
    .ok_or(error)
}

/// Decodes one datagram (`docs/protocols/ardrone.md` §3.2): header, checksum (verified first), then every option
/// by its tag and size. Known options are decoded from their leading bytes; unknown tags and
/// tag 27 of a size other than 216 or 480 are skipped and counted. Should a tag repeat, the last
/// one wins.
pub fn decode(packet: &[u8]) -> Result<Navdata, NavdataError> {
    let options = options(packet)?;
    let mut navdata = Navdata {
        state: options.state(),
        sequence: options.sequence(),
        vision_defined: options.vision_flag() != 0,
        checksum: options.checksum(),
        ..Navdata::default()
    };
    for option in options {
        navdata.option_count = navdata.option_count.saturating_add(1);
        let skipped = decode_option(&mut navdata, &option)?;
        if skipped {
            navdata.skipped_options = navdata.skipped_options.saturating_add(1);
        }
    }
    Ok(navdata)
}

/// Decodes one option into `navdata`; true when it was skipped.
fn decode_option(navdata: &mut Navdata, option: &RawOption<'_>) -> Result<bool, NavdataError> {
    match option.tag {
        tag::DEMO => navdata.demo = Some(read_layout(option)?),
        tag::TIME => navdata.time = Some(read_layout(option)?),
        tag::RAW_MEASURES => navdata.raw_measures = Some(read_layout(option)?),
        tag::PHYS_MEASURES => navdata.phys_measures = Some(read_layout(option)?),
        tag::GYROS_OFFSETS => navdata.gyros_offsets = Some(read_layout(option)?),
        tag::EULER_ANGLES => navdata.euler_angles = Some(read_layout(option)?),
        tag::PWM => navdata.pwm = Some(read_layout(option)?),
        tag::ALTITUDE => navdata.altitude = Some(read_layout(option)?),
        tag::WATCHDOG => navdata.watchdog = Some(read_layout(option)?),
        tag::PRESSURE_RAW => navdata.pressure_raw = Some(read_layout(option)?),
        tag::MAGNETO => navdata.magneto = Some(read_layout(option)?),
        tag::WIND_SPEED => navdata.wind_speed = Some(read_layout(option)?),
        tag::KALMAN_PRESSURE => navdata.kalman_pressure = Some(read_layout(option)?),
        tag::WIFI => navdata.wifi = Some(read_layout(option)?),
        // Tag 27's layout changed with the firmware (`docs/protocols/ardrone.md` §3.4): only the size tells which,
        // so only the two known sizes are decoded; zimmu_3000 (12 bytes) and others are opaque.
        tag::GPS => match option.size() {
            216 => navdata.gps = Some(Gps::Fw248(read_layout(option)?)),
            480 => navdata.gps = Some(Gps::Fw247(read_layout(option)?)),
            _ => return Ok(true),
        },
        _ => return Ok(true),
    }
    Ok(false)
}
