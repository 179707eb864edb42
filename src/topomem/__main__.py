from topomem.cli import app

app(prog_name="topomem")
