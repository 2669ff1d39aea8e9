//! PaVE video framing (TCP 5555): header decoding and frame reassembly (ardrone.md section 4).
