//! Small numerical building blocks: adaptive quadrature, root bracketing and ODE steps.
