"""View-completion stage (Ω2→Ω3): virtual targets, geometric conditions, completion, blending."""
