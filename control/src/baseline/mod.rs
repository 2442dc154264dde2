//! The comparison controllers: RBFNN-SMC, DO-ISMC and a PID (being written).
