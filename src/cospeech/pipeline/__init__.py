"""End-to-end pipeline behind ``cospeech demo``: world -> models -> styles -> videos -> report."""
