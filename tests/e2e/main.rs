//! The end-to-end tests of the `vrgps` binary, one module per area, in one test binary:
//! every integration test file would otherwise be a binary of its own, linked against
//! zenoh, OpenCV and the rest (eighteen links a build). Run one area with
//! `cargo test --test e2e faults::`, one test with its full name.

mod common;

mod audit;
mod calibration;
mod camera_node;
mod eval;
mod export;
mod faults;
mod lab;
mod labels;
mod python_interop;
mod recording;
mod review;
mod scripts;
mod serve;
mod simulate;
mod transport_security;
mod unity_client;
mod unity_package;
