//! Tactile input for the rig over UDP (work in progress).
