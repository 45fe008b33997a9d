"""Files in and out: bags and image folders, the output folder, TUM, atomic writing, the results bag."""
