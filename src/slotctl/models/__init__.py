"""Models: SlotTransport (f_enc, f_slot, f_dec, f_rec) and, later, the slot dynamics. Depend on torch alone."""
