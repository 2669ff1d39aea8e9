//! EtherCAT master for the omni base (work in progress, issue 7).
