"""Goal-directed planning: MPC over pushes in slot space (mpc), one step from images (step), closed loop (closed_loop)."""
