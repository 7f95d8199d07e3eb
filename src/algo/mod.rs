//! Learning algorithms: the agents they train and the loop that trains them.

pub mod ar_a3c;
