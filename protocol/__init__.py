"""What crosses a process boundary: the msgpack codec (``wire``) and the schema of every message (``messages``)."""
