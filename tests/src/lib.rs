//! Shared helpers of the loopback integration tests live in the test files themselves.
