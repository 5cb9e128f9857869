//! `nimbus bench`: run time against error, the paper's tables, machine facts.
