//! The one integration-test binary of drillid. Science tests drive the library's
//! `identify`; service tests start the real `coordinator` and `worker` binaries as
//! processes on loopback.

mod adaptive;
mod allocation;
mod backup;
mod browser;
mod calibration;
mod chaos;
mod deploy;
mod devtools;
mod disk_full;
mod fencing;
mod figures;
mod figures_png;
mod hangup;
mod identification;
mod lateral;
mod load;
mod local;
mod numerics;
mod openapi;
mod poison;
mod recipes;
mod service;
mod sharing;
mod slurm;
mod stop;
mod tls;
mod tokens;
