//! Transition-rule plug-ins (paper eqs. 4–6).
