//! # nlos-io (work in progress)
