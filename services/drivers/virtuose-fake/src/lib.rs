//! # virtuose-fake: a stand-in for the vendor's VirtuoseAPI shared library
//!
//! A `cdylib` that exports the C symbols of Haption's VirtuoseAPI that the leader's driver
//! uses (`virtOpen`, `virtSetForce`, `virtGetPosition`, …, with the signatures of the public
//! header), backed by simple device dynamics, so that the driver's real path — `dlopen` of a
//! user-supplied library, symbol resolution, C calls, error codes — runs on a machine without
//! the hardware. It is never linked into the system: the driver loads it from a path, exactly
//! as it loads the vendor's library.
//!
//! What it models (see [`device`]): an end effector held by an operator's hand (a
//! spring-damper grip pulling the handle toward the hand, plus the force the application
//! renders when powered in impedance mode, saturated as `virtSaturateTorque` says), inside a
//! mechanical workspace; dead-man, emergency stop and buttons; and per device three
//! articular angles that follow the operator's finger and yield to the articular force (one
//! HGlove finger is one such device). Faults are injected per device: at open time through
//! options in the address (`localhost#53210?fail=open`), at run time through two extra
//! symbols (`virtFakeCommand`, `virtFakeQuery`) that the real library does not have and the
//! driver never calls.
//!
//! It must never pretend to be more than that: it has no kinematics of the real arm, and
//! nothing in it is a measured property of the device.

#![allow(unsafe_code)]

pub mod device;
mod exports;

pub use device::{FakeDevice, Faults};
