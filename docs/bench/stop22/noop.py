def use(on):
    """No variant: both programs are the tree's (compile_ab.py on a tree without dense_walls)."""
