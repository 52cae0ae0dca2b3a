pub mod calibrate;
pub mod compare;
pub mod info;
pub mod reconstruct;
pub mod render;
pub mod validate;
