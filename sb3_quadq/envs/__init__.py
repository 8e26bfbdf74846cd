"""The paper's driving tasks as highway-env environments (registered with gymnasium on import)."""
