"""The control panel of one browser tab: widgets only. What they do is wired in ``client``; what
they say comes from ``facts``. Each tab builds its own (viser's client-scoped GUI), so its values
are its own."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import viser

from colonslam_explorer.export import COLOR_MODES
from colonslam_explorer.state import FRAMES, NO_SELECTION, POINT_COLOR_MODES

PREVIOUS, NEXT = "◀ previous", "next ▶"


@dataclass
class Panel:
    map_facts: viser.GuiMarkdownHandle
    legend: viser.GuiHtmlHandle
    node: viser.GuiDropdownHandle
    only_false: viser.GuiCheckboxHandle
    step: viser.GuiButtonGroupHandle
    filter_status: viser.GuiMarkdownHandle
    facts: viser.GuiMarkdownHandle
    frame: viser.GuiDropdownHandle
    frame_note: viser.GuiHtmlHandle
    export: viser.GuiButtonHandle
    export_colors: viser.GuiDropdownHandle
    gallery: viser.GuiFolderHandle
    gallery_note: viser.GuiMarkdownHandle
    replay: viser.GuiSliderHandle
    replay_caption: viser.GuiMarkdownHandle
    show_edges: viser.GuiCheckboxHandle
    show_labels: viser.GuiCheckboxHandle
    show_chain: viser.GuiCheckboxHandle
    show_frustums: viser.GuiCheckboxHandle
    show_points: viser.GuiCheckboxHandle
    point_colors: viser.GuiDropdownHandle
    node_folder: viser.GuiFolderHandle
    gallery_images: list = field(default_factory=list)

    def order_after_node(self, slot: int) -> float:
        """A GUI order placing an extension's folder after the Node folder, before the gallery."""
        return self.node_folder.order + 0.2 * (slot + 1)


def configure(gui: viser.GuiApi, title: str) -> None:
    """What every tab shares: the theme and the panel's title."""
    gui.configure_theme(control_width="large", show_share_button=False, brand_color=(190, 70, 90))
    gui.set_panel_label(title)


def build_panel(gui: viser.GuiApi, steps: int, has_labels: bool, legend_html: str,
                corrections: int = 0) -> Panel:
    map_facts = gui.add_markdown("")
    legend = gui.add_html(legend_html)
    with gui.add_folder("Node") as node_folder:
        node = gui.add_dropdown("Node", [NO_SELECTION], hint="or click a sphere")
        only_false = gui.add_checkbox("Only false loc.", False, disabled=not has_labels,
                                      hint="show only nodes holding a false localization (needs labels)")
        step = gui.add_button_group("False loc.", [PREVIOUS, NEXT], disabled=not has_labels)
        filter_status = gui.add_markdown("")
        facts = gui.add_markdown("_select a node: click a sphere or use the list above_")
        frame = gui.add_dropdown("3D frame", list(FRAMES),
                                 hint="the node's submaps registered into one frame, or each in its own")
        frame_note = gui.add_html("")
        export = gui.add_button("Export point cloud", icon=viser.Icon.DOWNLOAD, disabled=True,
                                hint="the node's submaps merged into one PLY, with a 'submap' attribute, in the 3D frame "
                                     "chosen above")
        export_colors = gui.add_dropdown("PLY colours", list(COLOR_MODES))
    with gui.add_folder("Keyframes", expand_by_default=True) as gallery:
        gallery_note = gui.add_markdown("")
    with gui.add_folder("Replay"):
        replay = gui.add_slider("After step" if corrections else "After submaps", min=0, max=steps,
                                step=1, initial_value=steps,
                                hint="the map as it stood after k submaps (then k corrections), rebuilt from "
                                     "the decisions")
        replay_caption = gui.add_markdown("")
    with gui.add_folder("Layers", expand_by_default=False):
        show_edges = gui.add_checkbox("Edges", True)
        show_labels = gui.add_checkbox("Node labels", True)
        show_chain = gui.add_checkbox("Linear chain", False, hint="the metric SLAM's submaps in time order")
        show_frustums = gui.add_checkbox("Keyframes", True, hint="camera frustums with thumbnails")
        show_points = gui.add_checkbox("Point clouds", True)
        point_colors = gui.add_dropdown("Point colours", list(POINT_COLOR_MODES))
    return Panel(map_facts=map_facts, legend=legend, node=node, only_false=only_false, step=step,
                 filter_status=filter_status, facts=facts, frame=frame, frame_note=frame_note, export=export, export_colors=export_colors,
                 gallery=gallery, gallery_note=gallery_note, replay=replay, replay_caption=replay_caption,
                 show_edges=show_edges, show_labels=show_labels, show_chain=show_chain,
                 show_frustums=show_frustums, show_points=show_points, point_colors=point_colors,
                 node_folder=node_folder)


def set_gallery(gui: viser.GuiApi, panel: Panel, sheets: list[tuple[str, np.ndarray]]) -> None:
    """Replace the gallery: one contact sheet per submap, sent as JPEG."""
    clear_gallery(panel)
    with panel.gallery:
        for label, sheet in sheets:
            panel.gallery_images.append(gui.add_image(sheet, label=label, format="jpeg", jpeg_quality=80))


def clear_gallery(panel: Panel) -> None:
    for image in panel.gallery_images:
        image.remove()
    panel.gallery_images.clear()
