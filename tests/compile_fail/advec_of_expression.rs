gr::constraint! {
    pub struct Kern;
    fields { phi, v^i }
    dt phi = advec(v) (phi phi);
}

fn main() {}
