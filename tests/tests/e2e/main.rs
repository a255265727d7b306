//! End-to-end tests: the real `server` and `worker` binaries on loopback, a temporary SQLite
//! file each; `web` adds a real browser. One module per concern.

mod auth;
mod bad_input;
mod convergence;
mod crashes;
mod deadline;
mod fields;
mod k8s;
mod leases;
mod requires;
mod slurm;
mod sql;
mod sweep;
mod tls;
mod web;
mod web_api;
