pub mod calibrate;
pub mod compare;
pub mod diagnose;
pub mod info;
pub mod merge;
pub mod reconstruct;
pub mod render;
pub mod validate;
