//! End-to-end tests: the real `server` and `worker` binaries on loopback, a temporary SQLite
//! file each; `web` adds a real browser. One module per concern.

mod auth;
mod bad_input;
mod campaign;
mod convergence;
mod crashes;
mod deadline;
mod fields;
mod k8s;
mod leases;
mod slurm;
mod sql;
mod sweep;
mod threads;
mod tls;
mod web;
mod web_api;
