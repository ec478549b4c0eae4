//! Golden test modules, one per component.

mod audio;
mod decode;
mod diffusion;
mod ecapa;
mod frames;
mod mdm;
mod ops;
mod weights;
