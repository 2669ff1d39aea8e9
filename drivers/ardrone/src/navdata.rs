//! Navdata (UDP 5554): decoding and encoding (ardrone.md section 3).
