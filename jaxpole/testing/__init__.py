"""Reference implementations for checking jaxpole: `jaxpole.testing.numpy_plant`, an
independent NumPy cart-pole (it imports nothing from jaxpole)."""
