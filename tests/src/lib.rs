//! kneexo-tests
