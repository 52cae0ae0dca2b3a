//! # nlos-fit (work in progress)
