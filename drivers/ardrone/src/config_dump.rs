//! The configuration dump of the control port (TCP 5559, ardrone.md section 4).
