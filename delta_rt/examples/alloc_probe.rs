//! Which iceoryx2 calls allocate? Counts the allocations of each call in a loop of 1000.
//! `cargo run --release -p delta_rt --example alloc_probe`
use iceoryx2::prelude::*;

#[global_allocator]
static ALLOC: delta_rt::alloc_count::CountingAlloc = delta_rt::alloc_count::CountingAlloc;

fn count(name: &str, mut f: impl FnMut()) {
    f();
    delta_rt::alloc_count::arm();
    for _ in 0..1000 {
        f();
    }
    println!(
        "{name:<20} {:?} allocations / 1000 calls",
        delta_rt::alloc_count::disarm()
    );
}

fn main() -> Result<(), Box<dyn core::error::Error>> {
    let node = NodeBuilder::new().create::<ipc::Service>()?;
    let name = format!("alloc_probe_{}", std::process::id());
    let svc = node
        .service_builder(&name.as_str().try_into()?)
        .publish_subscribe::<u64>()
        .open_or_create()?;
    let publisher = svc.publisher_builder().create()?;
    let sub = svc.subscriber_builder().create()?;
    let ev = node
        .service_builder(&format!("{name}_ev").as_str().try_into()?)
        .event()
        .open_or_create()?;
    let notifier = ev.notifier_builder().create()?;
    let listener = ev.listener_builder().create()?;
    count("send_copy", || {
        let _ = publisher.send_copy(1);
    });
    count("receive", || while let Ok(Some(_)) = sub.receive() {});
    count("send+receive", || {
        let _ = publisher.send_copy(1);
        while let Ok(Some(_)) = sub.receive() {}
    });
    count("notify", || {
        let _ = notifier.notify();
    });
    count("try_wait", || {
        let _ = listener.try_wait(|_| {});
    });
    count("notify+try_wait", || {
        let _ = notifier.notify();
        let _ = listener.try_wait(|_| {});
    });
    count("dynamic_config", || {
        let _ = svc.dynamic_config().number_of_subscribers();
    });
    Ok(())
}
