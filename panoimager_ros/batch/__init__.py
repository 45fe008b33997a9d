"""``panoimager batch``: many bags / image folders refined at once, on Ray (or one after another)."""
