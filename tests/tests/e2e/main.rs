//! End-to-end tests: the real `server` and `worker` binaries on loopback, a temporary SQLite
//! file each; `web` adds a real browser. One module per concern.

mod auth;
mod bad_input;
mod campaign;
mod convergence;
mod crashes;
mod deadline;
mod durability;
mod field_added;
mod fields;
mod frames;
mod group_keys;
mod health;
mod k8s;
mod leases;
mod numbers;
mod one_alpha;
mod openapi_fuzz;
mod precision;
mod protocol;
mod report;
mod report_page;
mod requires;
mod slurm;
mod sql;
mod sql_limits;
mod sweep;
mod threads;
mod tls;
mod validation_cost;
mod vtk;
mod web;
mod web_api;
mod web_frames;
