"""The wire: CAN/serial transports and motor-driver protocol codecs (host side)."""
