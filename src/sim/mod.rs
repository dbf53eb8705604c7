//! Scene simulator (placeholder module header replaced below).
