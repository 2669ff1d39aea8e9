//! The FRI 1.x datagrams (kuka_fri.md section 1): pure, little-endian, no allocation.
