//! The life of a job: a sweep's definition expanded into jobs ([`expansion`]) and submitted
//! ([`submission`]), their leases to
//! workers ([`leases`], with the memory of recent claims in [`lease_cache`]), and the
//! acceptance of their results ([`completion`], the stored form of a result in [`results`]).

pub mod completion;
pub mod expansion;
pub mod lease_cache;
pub mod leases;
pub mod results;
pub mod submission;
