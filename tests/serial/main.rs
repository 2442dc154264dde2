//! End-to-end tests of the serial path (`carpal devsim` on a pty, `carpal serve --device
//! serial:…`). They run on the wall clock, so they are a test binary of their own: cargo runs
//! test binaries one after another, and these never share the CPU with the virtual-clock
//! sessions of `tests/e2e`, which would starve the emulator's 1 kHz loop on a 2-core machine.
//! Within this binary they also run one at a time. Those of `serial::given_cpu_to_spare` need
//! more: a machine whose other work leaves the kernel's tty worker a CPU (docs/device-protocol.md,
//! "What the serial tests need").
//!
//! The binary counts allocations and frees per thread (`control/tests/common/counting_alloc.rs`,
//! shared with `control/tests/no_alloc.rs`), so that the tests that drive a `SerialDevice` as
//! the control thread does can check that it neither allocates nor frees, reconnecting included.

#[allow(dead_code)] // the shared harness; these tests use part of it
#[path = "../e2e/app.rs"]
mod app;
mod serial;

#[path = "../../control/tests/common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::allocations_during;
