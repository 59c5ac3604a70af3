"""Figure and section builders of ``vispos reproduce`` (one module per section; shared drawing helpers)."""
