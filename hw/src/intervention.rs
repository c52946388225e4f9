//! Human intervention inputs for the rig (work in progress).
