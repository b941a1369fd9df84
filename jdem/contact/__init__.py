"""Interaction laws (docs/MODEL.md §3-6): gravel springs, water pressure, water-gravel drag; and
the contacts gathered from the flat pair lists that they act on (:mod:`jdem.contact.pairs`)."""
