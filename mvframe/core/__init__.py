"""mvframe's core: scenes, cameras, proxy, buffers, components, hooks, plugin manager,
chain runner and run context. It imports no plugin and no dataset adapter."""
