//! kneexo-tests: the end-to-end tests of the harness live in `tests/` (this library is
//! empty). They run every shipped scenario of `../scenarios` against the built-in
//! simulator and hold each outcome in an insta snapshot, and check traces (determinism, a
//! trace cut short), model conformance under a leak, and how a bad scenario is reported.
