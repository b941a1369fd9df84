"""Pure interaction laws (MODEL.md §3-6): gravel springs, water pressure, water-gravel drag."""
