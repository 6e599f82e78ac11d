"""The deterministic core: Controller.step(now_s, frames_in) -> frames_out. No clock, no I/O."""
