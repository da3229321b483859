"""The vision racer's actor network f: pre-training and online learning (seeds 000/001)."""
