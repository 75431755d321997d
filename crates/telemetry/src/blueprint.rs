//! The viewer's default layout for the `mast` application: env `e`'s floor
//! plan (the agent, its path and the goal from above) and house in 3D
//! beside its camera (with the attention overlay), its maps,
//! the policy's decision, episode metrics, and the trainer's curves.
//! Every service sends it with its stream (the viewer keeps one); a user's
//! own layout in the viewer wins over it.

use rerun::blueprint::components::PanelState;
use rerun::blueprint::{
    BarChartView, Blueprint, ContainerLike, Horizontal, SelectionPanel, Spatial2DView,
    Spatial3DView, Tabs, TextLogView, TimeSeriesView, Vertical,
};

/// The layout, showing env `env`.
pub fn default_blueprint(env: u32) -> Blueprint {
    let e = format!("env/{env}");
    let plan: ContainerLike = Spatial2DView::new("floor plan")
        .with_origin(format!("{e}/plan"))
        .into();
    let world: ContainerLike = Spatial3DView::new("house")
        .with_origin(format!("{e}/world"))
        .into();
    let camera: ContainerLike = Tabs::new([
        Spatial2DView::new("rgb + attention")
            .with_origin(format!("{e}/camera"))
            .with_contents([format!("{e}/camera/rgb"), format!("{e}/camera/attention")])
            .into(),
        Spatial2DView::new("depth")
            .with_origin(format!("{e}/camera/depth"))
            .into(),
        Spatial2DView::new("semantic")
            .with_origin(format!("{e}/camera/semantic"))
            .into(),
    ])
    .into();
    let maps: ContainerLike = Horizontal::new([
        Spatial2DView::new("semantic map + attention")
            .with_origin(format!("{e}/map"))
            .with_contents([format!("{e}/map/semantic"), format!("{e}/map/attention")])
            .into(),
        Spatial2DView::new("occupancy map")
            .with_origin(format!("{e}/map/occupancy"))
            .into(),
    ])
    .into();
    let policy: ContainerLike = Horizontal::new([
        BarChartView::new("action probabilities")
            .with_origin(format!("{e}/policy/probabilities"))
            .into(),
        TimeSeriesView::new("value")
            .with_origin(format!("{e}/policy/value"))
            .into(),
        TextLogView::new("actions")
            .with_origin(format!("{e}/policy/action"))
            .into(),
    ])
    .into();
    let curves: ContainerLike = Tabs::new([
        TimeSeriesView::new("episodes")
            .with_origin(format!("{e}/episode"))
            .into(),
        TimeSeriesView::new("trainer").with_origin("trainer").into(),
    ])
    .into();
    // The house views get the most room; the selection panel opens on a click.
    Blueprint::new(
        Vertical::new([
            Horizontal::new([plan, world, camera]).into(),
            Horizontal::new([maps, policy]).into(),
            curves,
        ])
        .with_row_shares([2.5, 1.5, 1.0]),
    )
    .with_selection_panel(SelectionPanel::from_state(PanelState::Collapsed))
}

/// The layout of a replay check's divergence (`mast replay --check --rrd`):
/// env `env`'s recorded maps and actions beside the replayed ones, its
/// camera, both values on one plot, and what differed.
pub fn divergence_blueprint(env: u32) -> Blueprint {
    let side = |who: &str| -> ContainerLike {
        let e = format!("{who}/env/{env}");
        Vertical::new([
            Horizontal::new([
                Spatial2DView::new(format!("{who} semantic map"))
                    .with_origin(format!("{e}/map/semantic"))
                    .into(),
                Spatial2DView::new(format!("{who} occupancy map"))
                    .with_origin(format!("{e}/map/occupancy"))
                    .into(),
            ])
            .into(),
            TextLogView::new(format!("{who} actions"))
                .with_origin(format!("{e}/policy/action"))
                .into(),
        ])
        .into()
    };
    let camera: ContainerLike = Spatial2DView::new("camera")
        .with_origin(format!("env/{env}/camera/rgb"))
        .into();
    let values: ContainerLike = TimeSeriesView::new("value (recorded, replayed)")
        .with_contents([
            format!("recorded/env/{env}/policy/value"),
            format!("replayed/env/{env}/policy/value"),
        ])
        .into();
    let differences: ContainerLike = TextLogView::new("what differs")
        .with_origin("divergence")
        .into();
    Blueprint::new(
        Vertical::new([
            Horizontal::new([side("recorded"), side("replayed"), camera]).into(),
            Horizontal::new([values, differences]).into(),
        ])
        .with_row_shares([2.5, 1.0]),
    )
    .with_selection_panel(SelectionPanel::from_state(PanelState::Collapsed))
}
