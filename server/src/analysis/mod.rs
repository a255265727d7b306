//! What the service computes from the stored jobs and runs: the fits of alpha ([`fits`]), the
//! convergence studies ([`convergence`]), a sweep's status and progress ([`status`]) and its
//! live feed ([`feed`]), the estimate of a submission ([`estimate`]) from the measured rates
//! ([`rates`]), and the settings derived from the outputs a sweep requires ([`requires`]).

pub mod convergence;
pub mod estimate;
pub mod feed;
pub mod fits;
pub mod frames;
pub mod precision;
pub mod rates;
pub mod requires;
pub mod status;
