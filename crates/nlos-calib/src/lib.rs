//! # nlos-calib (work in progress)
