//! Physics and behaviour tests of the `dem` engine, one module per concern. Every assertion
//! compares a measured number with theory or the paper, within a stated tolerance.

mod collisions;
mod depth;
mod determinism;
mod energy;
mod fixtures;
mod friction;
mod neighbours;
mod packing;
mod plate;
mod uplift;
mod validation;
